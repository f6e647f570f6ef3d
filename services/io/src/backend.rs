//! The hardware interface the I/O process drives, and its simulated implementation.
//!
//! Owns the seam where real hardware plugs in: apply a force, sample the sensors at a time. It
//! must not know IPC, clocks or the control law: the caller passes monotonic times in.

use crate::plant::{Drive, Plant, PlantState};
use crate::sensors::{SensorReading, Sensors};

/// A drive with its sensors: what the I/O process talks to.
pub trait DriveBackend {
    /// Applies `force` (N, already validated and saturated) from now on.
    ///
    /// The caller must call it at the instant the command arrives: a late command then acts
    /// late. Real hardware acts on the call itself; a simulation needs that instant, so prefer
    /// [`DriveBackend::apply_force_at`].
    fn apply_force(&mut self, force: f64);

    /// Advances to monotonic time `t` (s) and samples the sensors there.
    fn sample(&mut self, t: f64) -> SensorReading;

    /// True plant state when known (simulation only), for verification.
    fn truth(&self) -> Option<PlantState>;

    /// Lets time run to `t` (s) under the force already applied, without sampling. Real
    /// hardware runs by itself: the default does nothing.
    fn advance_to(&mut self, _t: f64) {}

    /// Applies `force` from monotonic time `t` (s), the instant the command arrived: the
    /// previous force acts up to `t`, then this one.
    fn apply_force_at(&mut self, t: f64, force: f64) {
        self.advance_to(t);
        self.apply_force(force);
    }

    /// The drive's own motor velocity at monotonic time `t` (s), m/s, which its quick stop
    /// brakes on (a servo drive measures it from its encoder every cycle). The default reads
    /// the simulated truth after [`DriveBackend::advance_to`]; real hardware overrides it with
    /// the drive's velocity, or returns `None`, and the drive then ends a quick stop in torque
    /// off at once instead of braking blind.
    fn motor_velocity(&mut self, t: f64) -> Option<f64> {
        self.advance_to(t);
        self.truth().map(|s| s.v1)
    }

    /// Engages (true) or releases the motor's holding brake from now on. A drive engages it
    /// whenever it removes torque, so a stopped axis stays where it stopped. Real hardware
    /// drives its brake output here; the default does nothing.
    fn set_holding_brake(&mut self, _engaged: bool) {}
}

/// The simulated plant, drive and sensors behind the [`DriveBackend`] interface.
///
/// Time only moves forward: a `t` at or before the backend's time integrates nothing.
#[derive(Debug, Clone)]
pub struct SimulatedBackend {
    plant: Plant,
    sensors: Sensors,
    drive: Drive,
    force: f64,
    t: f64,
}

impl SimulatedBackend {
    /// Starts at time `t0` (s) with no force applied.
    pub fn new(plant: Plant, sensors: Sensors, drive: Drive, t0: f64) -> Self {
        Self {
            plant,
            sensors,
            drive,
            force: 0.0,
            t: t0,
        }
    }

    /// Time the plant has been integrated to, s.
    pub fn time(&self) -> f64 {
        self.t
    }

    /// Force currently applied, after the drive's limit, N.
    pub fn force(&self) -> f64 {
        self.force
    }

    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    pub fn drive(&self) -> &Drive {
        &self.drive
    }

    pub fn sensors_mut(&mut self) -> &mut Sensors {
        &mut self.sensors
    }
}

impl DriveBackend for SimulatedBackend {
    /// The drive limits the force once more, so the plant never sees more than its limit
    /// (counted in [`Drive::saturations`]).
    fn apply_force(&mut self, force: f64) {
        self.force = self.drive.command(force).applied;
    }

    fn sample(&mut self, t: f64) -> SensorReading {
        self.advance_to(t);
        let state = self.plant.state();
        let (_, a2) = Plant::accelerations(self.plant.params(), &state, self.force);
        self.sensors.sample(&state, a2)
    }

    fn truth(&self) -> Option<PlantState> {
        Some(self.plant.state())
    }

    fn set_holding_brake(&mut self, engaged: bool) {
        self.plant.set_brake(if engaged {
            crate::plant::HOLDING_BRAKE
        } else {
            0.0
        });
    }

    fn advance_to(&mut self, t: f64) {
        if t > self.t {
            self.plant.advance(self.force, t - self.t);
            self.t = t;
        }
    }
}
