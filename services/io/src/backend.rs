//! The hardware interface the I/O process drives, and its simulated implementation.
//!
//! Owns the seam where real hardware plugs in: a machine of one or more axes (up to
//! [`MAX_AXES`]), each a drive with its sensors; apply every axis's force from an instant,
//! sample an axis's sensors at a time. The axes are one device because a simulated machine
//! is one coupled plant (a flexible axis's stiffness may follow another axis's load position,
//! [`crate::machine`]): it is advanced jointly, under every axis's force at once. It must not
//! know IPC, clocks or the control law: the caller passes monotonic times in.

use crate::drive_logic::DriveState;
use crate::machine::{Machine, MachineError};
use crate::plant::{Drive, PlantState, HOLDING_BRAKE};
use crate::sensors::{SensorReading, Sensors};
use ipc_types::machine::{AxisPlant, StiffnessLaw, MAX_AXES};
use ipc_types::PlantParams;

/// The drives and sensors of a machine: what the I/O process talks to. Axes are indexed
/// `0..axis_count()` as the machine's axes.
pub trait DriveBackend {
    /// Number of axes, 1 ..= [`MAX_AXES`].
    fn axis_count(&self) -> usize;

    /// Applies `forces` (N, one per axis, already validated and saturated) from now on.
    ///
    /// The caller must call it at the instant the commands arrive: a late command then acts
    /// late. Real hardware acts on the call itself; a simulation needs that instant, so prefer
    /// [`DriveBackend::apply_forces_at`].
    fn apply_forces(&mut self, forces: &[f64]);

    /// Advances to monotonic time `t` (s) and samples axis `axis`'s sensors there. Call once
    /// per axis and sample instant (a delayed sensor counts calls).
    fn sample(&mut self, axis: usize, t: f64) -> SensorReading;

    /// Samples every axis at `t` into `out[..axis_count()]`, in axis order.
    fn sample_all(&mut self, t: f64, out: &mut [SensorReading]) {
        for (i, r) in out.iter_mut().enumerate().take(self.axis_count()) {
            *r = self.sample(i, t);
        }
    }

    /// True state of axis `axis` when known (simulation only), for verification.
    fn truth(&self, axis: usize) -> Option<PlantState>;

    /// Lets time run to `t` (s) under the forces already applied, without sampling. Real
    /// hardware runs by itself: the default does nothing.
    fn advance_to(&mut self, _t: f64) {}

    /// Applies `forces` from monotonic time `t` (s), the instant the commands arrived: the
    /// previous forces act on every axis up to `t`, then these.
    fn apply_forces_at(&mut self, t: f64, forces: &[f64]) {
        self.advance_to(t);
        self.apply_forces(forces);
    }

    /// Axis `axis`'s motor velocity at monotonic time `t` (s), m/s, which its drive's quick
    /// stop brakes on (a servo drive measures it from its encoder every cycle). The default
    /// reads the simulated truth after [`DriveBackend::advance_to`]; real hardware overrides
    /// it with the drive's velocity, or returns `None`, and the drive then ends a quick stop in
    /// torque off at once instead of braking blind.
    fn motor_velocity(&mut self, axis: usize, t: f64) -> Option<f64> {
        self.advance_to(t);
        self.truth(axis).map(|s| s.v1)
    }

    /// Engages (true) or releases axis `axis`'s holding brake from now on. A drive engages it
    /// whenever it removes torque, so a stopped axis stays where it stopped. Real hardware
    /// drives its brake output here; the default does nothing.
    fn set_holding_brake(&mut self, _axis: usize, _engaged: bool) {}

    /// Tells the hardware what the I/O loop's drive logic made of axis `axis` (enabled,
    /// quick stopping, torque off, disabled): a real drive is walked to the matching state
    /// of its own. Called at every drive cycle; the default does nothing.
    fn drive_state(&mut self, _axis: usize, _state: DriveState) {}

    /// [`FaultFlags`](ipc_types::messages::FaultFlags) bits the hardware itself reports for
    /// axis `axis` at the last sample (e.g. DRIVE: the drive is in fault). Default none.
    fn hardware_faults(&self, _axis: usize) -> u32 {
        0
    }

    /// False when the last sample read nothing new from the hardware (a bus exchange failed
    /// or came back incomplete): no frame is published from it. Default true.
    fn fresh(&self) -> bool {
        true
    }

    /// The round trip of the last sample's exchange with the hardware, ns, once (then
    /// `None` until the next sample). Default none: nothing crosses a wire.
    fn take_round_trip_ns(&mut self) -> Option<u64> {
        None
    }

    /// True when a sample is taken at the call, not at the instant `t` passed in (a bus
    /// exchange without latching at a sync pulse): then a late call samples late. A
    /// simulation integrates to `t` and samples there: false.
    fn samples_when_called(&self) -> bool {
        false
    }

    /// The fieldbus's counters, on hardware behind one. Default none.
    fn bus_counts(&self) -> Option<ipc_types::summary::BusCounts> {
        None
    }
}

/// The simulated machine behind the [`DriveBackend`] interface: the coupled [`Machine`], one
/// [`Sensors`] and one [`Drive`] (the force limit) per axis.
///
/// Sensor conventions (as the offline machine simulator's): every axis's encoder reads its
/// x1 (for a rigid axis the mass itself, x1 = x2), its accelerometer its x2'' (for a rigid axis
/// the mass's acceleration), its laser its x2 in a window centred where the caller says.
///
/// Time only moves forward: a `t` at or before the backend's time integrates nothing.
#[derive(Debug, Clone)]
pub struct SimulatedBackend {
    machine: Machine,
    sensors: Vec<Sensors>,
    drives: Vec<Drive>,
    forces: [f64; MAX_AXES],
    t: f64,
}

/// Why a simulated backend cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BackendError {
    #[error(transparent)]
    Machine(#[from] MachineError),
    #[error("a machine of {axes} axes with {sensors} sensor sets and {drives} drives: one each per axis")]
    LengthMismatch {
        axes: usize,
        sensors: usize,
        drives: usize,
    },
    #[error("a machine needs at least one axis")]
    NoAxis,
}

impl SimulatedBackend {
    /// The machine with one sensor set and one drive per axis (in axis order), starting at time
    /// `t0` (s) with no force applied. Allocates here only.
    pub fn new(
        machine: Machine,
        sensors: Vec<Sensors>,
        drives: Vec<Drive>,
        t0: f64,
    ) -> Result<Self, BackendError> {
        if machine.is_empty() {
            return Err(BackendError::NoAxis);
        }
        if sensors.len() != machine.len() || drives.len() != machine.len() {
            return Err(BackendError::LengthMismatch {
                axes: machine.len(),
                sensors: sensors.len(),
                drives: drives.len(),
            });
        }
        Ok(Self {
            machine,
            sensors,
            drives,
            forces: [0.0; MAX_AXES],
            t: t0,
        })
    }

    /// One flexible axis of `params` whose stiffness follows its own load (Eq. 7), in state
    /// `initial`: the single-axis plant of [`crate::plant::Plant`], integrated by the machine
    /// (the same trajectory).
    pub fn single(
        params: PlantParams,
        initial: PlantState,
        sensors: Sensors,
        drive: Drive,
        t0: f64,
    ) -> Self {
        let axis = AxisPlant::Flexible {
            plant: params,
            stiffness: StiffnessLaw::OwnLoad,
        };
        let machine = Machine::new(&[axis], &[initial]).expect("one axis is a valid machine");
        Self::new(machine, vec![sensors], vec![drive], t0).expect("one of each")
    }

    /// Time the machine has been integrated to, s.
    pub fn time(&self) -> f64 {
        self.t
    }

    /// Force currently applied to axis `axis`, after its drive's limit, N.
    pub fn force(&self, axis: usize) -> f64 {
        self.forces[..self.machine.len()][axis]
    }

    pub fn machine(&self) -> &Machine {
        &self.machine
    }

    pub fn drive(&self, axis: usize) -> &Drive {
        &self.drives[axis]
    }

    pub fn sensors_mut(&mut self, axis: usize) -> &mut Sensors {
        &mut self.sensors[axis]
    }

    /// (x1'', x2'') of every axis now, under the applied forces and brakes.
    fn accelerations(&self) -> [(f64, f64); MAX_AXES] {
        let n = self.machine.len();
        let mut acc = [(0.0, 0.0); MAX_AXES];
        self.machine
            .accelerations(self.machine.states(), &self.forces[..n], &mut acc[..n]);
        acc
    }
}

impl DriveBackend for SimulatedBackend {
    fn axis_count(&self) -> usize {
        self.machine.len()
    }

    /// Each axis's drive limits its force once more, so the plant never sees more than the
    /// limit (counted in [`Drive::saturations`]).
    ///
    /// # Panics
    /// If `forces` is not one per axis.
    fn apply_forces(&mut self, forces: &[f64]) {
        let n = self.machine.len();
        assert_eq!(forces.len(), n, "forces for {n} axes");
        for ((f, d), &u) in self.forces.iter_mut().zip(&mut self.drives).zip(forces) {
            *f = d.command(u).applied;
        }
    }

    fn sample(&mut self, axis: usize, t: f64) -> SensorReading {
        self.advance_to(t);
        let acc = self.accelerations();
        let state = self.machine.state(axis);
        self.sensors[axis].sample(&state, acc[axis].1)
    }

    fn sample_all(&mut self, t: f64, out: &mut [SensorReading]) {
        self.advance_to(t);
        let acc = self.accelerations();
        for (i, r) in out.iter_mut().enumerate().take(self.machine.len()) {
            *r = self.sensors[i].sample(&self.machine.state(i), acc[i].1);
        }
    }

    fn truth(&self, axis: usize) -> Option<PlantState> {
        Some(self.machine.state(axis))
    }

    fn set_holding_brake(&mut self, axis: usize, engaged: bool) {
        self.machine
            .set_brake(axis, if engaged { HOLDING_BRAKE } else { 0.0 });
    }

    fn advance_to(&mut self, t: f64) {
        if t > self.t {
            let n = self.machine.len();
            self.machine.advance(&self.forces[..n], t - self.t);
            self.t = t;
        }
    }
}
