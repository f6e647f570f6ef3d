//! The backend a run selects (`[io] backend`): the simulated machine or the EtherCAT bus,
//! behind one [`DriveBackend`] the I/O loop is built on.

use crate::backend::{DriveBackend, SimulatedBackend};
use crate::drive_logic::DriveState;
use crate::ethercat::EthercatBackend;
use crate::plant::PlantState;
use crate::sensors::SensorReading;

/// One of the backends, chosen at start-up; the loop calls through without allocation.
/// (Built once per process: the simulated machine's size needs no box.)
#[allow(clippy::large_enum_variant)]
pub enum Hardware {
    Simulated(SimulatedBackend),
    Ethercat(EthercatBackend),
}

macro_rules! each {
    ($self:ident, $b:ident => $e:expr) => {
        match $self {
            Hardware::Simulated($b) => $e,
            Hardware::Ethercat($b) => $e,
        }
    };
}

impl Hardware {
    pub fn name(&self) -> &'static str {
        match self {
            Hardware::Simulated(_) => "sim",
            Hardware::Ethercat(_) => "ethercat",
        }
    }

    pub fn ethercat(&self) -> Option<&EthercatBackend> {
        match self {
            Hardware::Ethercat(b) => Some(b),
            Hardware::Simulated(_) => None,
        }
    }
}

impl DriveBackend for Hardware {
    fn axis_count(&self) -> usize {
        each!(self, b => b.axis_count())
    }
    fn apply_forces(&mut self, forces: &[f64]) {
        each!(self, b => b.apply_forces(forces))
    }
    fn sample(&mut self, axis: usize, t: f64) -> SensorReading {
        each!(self, b => b.sample(axis, t))
    }
    fn sample_all(&mut self, t: f64, out: &mut [SensorReading]) {
        each!(self, b => b.sample_all(t, out))
    }
    fn truth(&self, axis: usize) -> Option<PlantState> {
        each!(self, b => b.truth(axis))
    }
    fn advance_to(&mut self, t: f64) {
        each!(self, b => b.advance_to(t))
    }
    fn apply_forces_at(&mut self, t: f64, forces: &[f64]) {
        each!(self, b => b.apply_forces_at(t, forces))
    }
    fn motor_velocity(&mut self, axis: usize, t: f64) -> Option<f64> {
        each!(self, b => b.motor_velocity(axis, t))
    }
    fn set_holding_brake(&mut self, axis: usize, engaged: bool) {
        each!(self, b => b.set_holding_brake(axis, engaged))
    }
    fn drive_state(&mut self, axis: usize, state: DriveState) {
        each!(self, b => b.drive_state(axis, state))
    }
    fn hardware_faults(&self, axis: usize) -> u32 {
        each!(self, b => b.hardware_faults(axis))
    }
    fn fresh(&self) -> bool {
        each!(self, b => b.fresh())
    }
    fn take_round_trip_ns(&mut self) -> Option<u64> {
        each!(self, b => b.take_round_trip_ns())
    }
    fn samples_when_called(&self) -> bool {
        each!(self, b => b.samples_when_called())
    }
    fn bus_counts(&self) -> Option<ipc_types::summary::BusCounts> {
        each!(self, b => b.bus_counts())
    }
}
