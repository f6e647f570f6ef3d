//! The I/O loop of a machine of three axes (`launch/robot.toml`: X flexible with its stiffness
//! following Y's load, Eq. 3; Y and Z rigid), driven through fake ports: one frame per sample
//! instant carries every axis at the same t_k under one seq; each axis's drive is its own (one
//! disabled or acknowledged leaves the others as they are); a container with one bad slot is
//! rejected whole and counted; a sensor fault acts on the axis it names and a frame fault on the
//! whole frame; X's stiffness follows Y's load position while the loop runs; a stalled process
//! leaves every drive to trip on time in the gap (and a rigid axis's quick stop that never
//! ends, a known issue of the drive logic, is pinned by an ignored test).

mod common;

use common::{Commands, Frames};
use flexaxis_io::drive_logic::{DriveState, Transition};
use flexaxis_io::faults::IoFaults;
use flexaxis_io::io_loop::{
    machine_limits, simulated_machine_backend, IoEvent, IoEventKind, IoLoop, Tick, Timing,
};
use flexaxis_io::{DriveBackend, SimulatedBackend};
use flexaxis_rt::EventQueue;
use ipc_types::config::RuntimeSection;
use ipc_types::faults::{Scenario, StartClock};
use ipc_types::machine::{AxisPlant, MachineParams};
use ipc_types::machine_config::MachineConfig;
use ipc_types::messages::{
    DriveCommand, DriveStatus, FaultFlags, LawCode, Limits, MachineCommand, MachineSample,
    RejectKind, SensorFrame, SeqGate,
};
use std::sync::Arc;

const EPOCH: u64 = 1_000_000_000;
const X: usize = 0;
const Y: usize = 1;
const Z: usize = 2;

struct Rig {
    io: IoLoop<SimulatedBackend>,
    events: Arc<EventQueue<IoEvent>>,
    timing: Timing,
    limits: Vec<Limits>,
    commands: Commands,
    frames: Frames,
    seq: u64,
    j: u64,
}

impl Rig {
    fn new(m: &MachineConfig) -> Self {
        Self::of(&m.machine, &m.runtime)
    }

    fn of(machine: &MachineParams, runtime: &RuntimeSection) -> Self {
        let timing = Timing::for_machine(machine, runtime, EPOCH);
        let limits = machine_limits(machine);
        let events = Arc::new(EventQueue::new(4096));
        let io = IoLoop::for_machine(
            simulated_machine_backend(machine, 0.0).unwrap(),
            machine,
            runtime,
            &limits,
            timing,
            None,
            Some(events.clone()),
        )
        .unwrap();
        Self {
            io,
            events,
            timing,
            limits,
            commands: Commands::default(),
            frames: Frames::default(),
            seq: 0,
            j: 0,
        }
    }

    /// The container of `slots` (force, enable) per axis, answering the last frame.
    fn container(&mut self, slots: &[(f64, bool)]) -> MachineCommand {
        let last = self.frames.0.last().copied();
        self.seq += 1;
        let t = self.timing.at(self.j);
        let cmds: Vec<DriveCommand> = slots
            .iter()
            .enumerate()
            .map(|(i, &(force, enable))| {
                let (fs, ft) = last.map_or((0, 0), |m| (m.axes[i].seq, m.axes[i].t_ns));
                DriveCommand::new(self.seq, t, force, enable, LawCode::Industrial, fs, ft)
            })
            .collect();
        common::container(&cmds)
    }

    /// Runs `sub_ticks` sub-ticks on time, a container of `slots(axis)` one sub-tick after
    /// every sample instant.
    fn run(&mut self, sub_ticks: u64, slots: impl Fn(usize) -> (f64, bool)) {
        let n = self.io.axis_count();
        for _ in 0..sub_ticks {
            if self.j % self.timing.ratio == 1 && !self.frames.0.is_empty() {
                let s: Vec<_> = (0..n).map(&slots).collect();
                let c = self.container(&s);
                self.commands.0.push_back(c);
            }
            self.tick();
        }
    }

    fn tick(&mut self) {
        let woke = self.timing.at(self.j);
        self.io.sub_tick(
            Tick {
                index: self.j,
                missed: 0,
                woke_ns: woke,
            },
            &mut self.commands,
            &mut self.frames,
        );
        self.j += 1;
    }

    fn last(&self, axis: usize) -> SensorFrame {
        self.frames.0.last().unwrap().axes[axis]
    }

    fn state(&self, axis: usize) -> DriveState {
        self.io.drive(axis).state()
    }

    fn drive_events(&self) -> Vec<(usize, Transition)> {
        let mut v = Vec::new();
        self.events.drain(|e| {
            if let IoEventKind::Drive(tr) = e.kind {
                v.push((e.axis.expect("a drive event names its axis"), tr));
            }
        });
        v
    }
}

fn robot() -> MachineConfig {
    let m = common::robot();
    assert_eq!(
        m.machine
            .axes
            .iter()
            .map(|a| a.name.as_str())
            .collect::<Vec<_>>(),
        ["x", "y", "z"]
    );
    assert!(m.machine.axes[X].plant.is_flexible());
    assert!(!m.machine.axes[Y].plant.is_flexible() && !m.machine.axes[Z].plant.is_flexible());
    m
}

#[test]
fn every_frame_carries_every_axis_at_one_instant_under_one_seq() {
    let m = robot();
    let mut rig = Rig::new(&m);
    rig.run(400, |_| (0.0, true));
    let mut gate = SeqGate::new();
    assert_eq!(rig.frames.0.len(), 100);
    for (k, f) in rig.frames.0.iter().enumerate() {
        // The container is valid against every axis's own limits (its seq, t_ns and slots).
        gate.check_sample(f, &rig.limits).unwrap();
        assert_eq!(f.seq, k as u64 + 1);
        assert_eq!(f.t_ns, rig.timing.at(4 * k as u64), "sampled at t_k");
        assert_eq!(f.axis_count, 3);
        for s in f.used() {
            assert_eq!((s.seq, s.t_ns), (f.seq, f.t_ns));
        }
    }
    let last = *rig.frames.0.last().unwrap();
    for (i, s) in last.used().iter().enumerate() {
        assert!(
            s.drive_status().contains(DriveStatus::ENABLED),
            "axis {i} enabled"
        );
        // Each axis's own truth at t_k, and its encoder reading it (to its resolution; a rigid
        // axis's encoder reads the mass itself).
        let res = m.machine.axes[i].sensors.encoder_resolution;
        assert!(
            (s.x1 - m.machine.path.start[i]).abs() <= res,
            "axis {i}: {s:?}"
        );
        assert!((s.x2_true - m.machine.path.start[i]).abs() < 1e-12);
    }
    // Each laser window is centred on its axis's target: Z's target is where Z stands, X's
    // is 0.9 m away.
    assert!(last.axes[Z].laser_valid() && !last.axes[X].laser_valid());
    assert!((last.axes[Z].laser - 0.315).abs() < 1e-12);
    // Every axis's drive has taken every container.
    for i in 0..3 {
        assert_eq!(rig.io.drive(i).last_cmd().seq, rig.seq);
    }
}

#[test]
fn each_axis_has_its_own_drive() {
    let m = robot();
    let mut rig = Rig::new(&m);
    rig.run(200, |_| (0.0, true));
    assert_eq!(
        rig.drive_events(),
        vec![
            (X, Transition::Enabled),
            (Y, Transition::Enabled),
            (Z, Transition::Enabled)
        ]
    );

    // Y alone disabled: its quick stop ends in Disabled at once (at rest), the others stay.
    rig.run(100, |i| (0.0, i != Y));
    assert_eq!(rig.state(Y), DriveState::Disabled);
    assert_eq!(
        (rig.state(X), rig.state(Z)),
        (DriveState::Enabled, DriveState::Enabled)
    );
    assert_eq!(
        rig.drive_events(),
        vec![
            (
                Y,
                Transition::QuickStop(flexaxis_io::drive_logic::StopCause::Disable)
            ),
            (Y, Transition::Disabled)
        ]
    );
    let f = rig.last(Y);
    assert!(f.drive_status().contains(DriveStatus::TORQUE_OFF));
    assert!(rig.last(X).drive_status().contains(DriveStatus::ENABLED));

    // The controller falls silent: every enabled drive trips its own watchdog (Y, disabled,
    // has none to trip).
    let silence = (m.runtime.watchdog_ms * 1e6) as u64 / rig.timing.sub_period_ns + 40;
    for _ in 0..silence {
        rig.tick();
    }
    assert_eq!(
        (rig.state(X), rig.state(Z)),
        (DriveState::TorqueOff, DriveState::TorqueOff)
    );
    assert_eq!(rig.state(Y), DriveState::Disabled);
    let trips: Vec<_> = rig
        .drive_events()
        .into_iter()
        .filter(|(_, t)| *t == Transition::WatchdogTripped)
        .map(|(a, _)| a)
        .collect();
    assert_eq!(trips, vec![X, Z]);
    for (i, d) in rig.io.drives().iter().enumerate() {
        assert_eq!(d.counters().watchdog_trips, u64::from(i != Y), "axis {i}");
    }
    assert!(rig.last(X).fault().contains(FaultFlags::COMMAND_TIMEOUT));
    assert!(!rig.last(Y).fault().contains(FaultFlags::COMMAND_TIMEOUT));

    // Only Z is acknowledged (enable=0); X's enable=1 is ignored by its latched drive and Y
    // enables again.
    rig.run(40, |i| (0.0, i != Z));
    assert_eq!(rig.state(Z), DriveState::Disabled);
    assert_eq!(rig.state(X), DriveState::TorqueOff);
    assert_eq!(rig.state(Y), DriveState::Enabled);
    assert!(rig.io.drive(X).counters().ignored > 0);
    assert_eq!(rig.io.drive(Z).counters().ignored, 0);
    assert_eq!(rig.io.drive(Z).counters().latch_clears, 1);
    assert_eq!(rig.io.drive(X).counters().latch_clears, 0);

    // The summary: the first axis at the top level, every axis under its name.
    let s = rig.io.summary(0);
    assert_eq!(s.drive.state, "torque_off");
    assert_eq!(s.axes["x"].drive.state, "torque_off");
    assert_eq!(s.axes["y"].drive.state, "enabled");
    assert_eq!(s.axes["z"].drive.state, "disabled");
    assert!(s.axes["z"].drive.torque_off);
    assert_eq!(s.axes["y"].drive.watchdog_trips, 0);
    assert_eq!(s.commands.ignored, s.axes["x"].drive.ignored);
    assert_eq!(s.drive, s.axes["x"].drive);
    assert_eq!(s.final_plant, s.axes["x"].final_plant);
    assert!(s.axes["z"].final_plant.is_some());
}

#[test]
fn a_container_with_one_bad_slot_is_rejected_whole_and_counted() {
    let m = robot();
    let mut rig = Rig::new(&m);
    rig.run(40, |_| (0.0, true));
    let accepted = rig.io.gate().accepted;
    let seq_before: Vec<u64> = (0..3).map(|i| rig.io.drive(i).last_cmd().seq).collect();
    let z_limit = m.machine.axes[Z].plant.force_limit();
    assert!(m.machine.axes[X].plant.force_limit() > 1.5 * z_limit);

    // 1.5 x Z's limit: within X's and Y's limits, beyond Z's own.
    let bad = rig.container(&[(100.0, true), (100.0, true), (1.5 * z_limit, true)]);
    rig.commands.0.push_back(bad);
    // A container of two axes on a machine of three: the container's own reject.
    let mut short = rig.container(&[(100.0, true), (100.0, true), (100.0, true)]);
    short.axis_count = 2;
    short.axes[2] = DriveCommand::default();
    rig.commands.0.push_back(short);
    rig.tick();

    assert_eq!(rig.io.gate().accepted, accepted);
    assert_eq!(rig.io.gate().rejects.get(RejectKind::OutOfRange), 1);
    assert_eq!(rig.io.gate().rejects.get(RejectKind::BadCount), 1);
    assert_eq!(rig.io.gate().rejects.total(), 2);
    assert_eq!(
        (
            rig.io.rejects_of_axis(X),
            rig.io.rejects_of_axis(Y),
            rig.io.rejects_of_axis(Z)
        ),
        (0, 0, 1)
    );
    assert_eq!(rig.io.rejects_of_container(), 1);
    // Nothing of them reached any drive.
    for (i, &before) in seq_before.iter().enumerate() {
        assert_eq!(rig.io.drive(i).last_cmd().seq, before, "axis {i}");
        assert_eq!(rig.io.drive(i).last_force(), 0.0, "axis {i}");
    }
    let mut rejected = Vec::new();
    rig.events.drain(|e| {
        if let IoEventKind::CommandRejected(k) = e.kind {
            rejected.push((e.axis, k));
        }
    });
    assert_eq!(
        rejected,
        vec![
            (Some(Z), RejectKind::OutOfRange),
            (None, RejectKind::BadCount)
        ]
    );
    // The stream goes on: the next good container is taken by every drive.
    rig.run(4, |_| (100.0, true));
    for i in 0..3 {
        assert_eq!(rig.io.drive(i).last_cmd().seq, rig.seq, "axis {i}");
        assert_eq!(rig.io.drive(i).last_force(), 100.0, "axis {i}");
    }
    let s = rig.io.summary(0);
    assert_eq!(s.commands.rejected, 2);
    assert_eq!(s.commands.rejected_by_axis["z"], 1);
    assert_eq!(s.commands.rejected_container, 1);
    assert_eq!(s.axes["z"].drive.rejected_slots, 1);
}

#[test]
fn a_sensor_fault_acts_on_the_axis_it_names() {
    let m = robot();
    let mut rig = Rig::new(&m);
    let scenario = Scenario::from_toml_str(
        "[[fault]]\nname = \"y_nan\"\nkind = \"accel_nan\"\naxis = \"y\"\nexpect = \"fault\"\n",
    )
    .unwrap();
    let names: Vec<&str> = m.machine.axes.iter().map(|a| a.name.as_str()).collect();
    rig.io
        .set_faults(IoFaults::new(&scenario, StartClock::fixed(EPOCH), 1, &names).unwrap());
    rig.run(40, |_| (0.0, true));
    let f = *rig.frames.0.last().unwrap();
    assert_eq!(
        f.axes[Y].fault & FaultFlags::ACCELEROMETER,
        FaultFlags::ACCELEROMETER
    );
    assert!(f.axes[Y].drive_status().contains(DriveStatus::FAULT));
    for i in [X, Z] {
        assert_eq!(f.axes[i].fault, 0, "axis {i}");
        assert!(!f.axes[i].drive_status().contains(DriveStatus::FAULT));
    }
    let s = rig.io.summary(0);
    assert_eq!(s.axes["y"].sensor_checks.accel_flagged, 10);
    assert_eq!(s.axes["x"].sensor_checks.accel_flagged, 0);
    assert_eq!(s.faults.injected[0].axis.as_deref(), Some("y"));
    // A name the machine does not have is refused when the faults are built.
    let bad = Scenario::from_toml_str(
        "[[fault]]\nname = \"w_nan\"\nkind = \"accel_nan\"\naxis = \"w\"\nexpect = \"fault\"\n",
    )
    .unwrap();
    let e = IoFaults::new(&bad, StartClock::fixed(EPOCH), 1, &names)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("w_nan") && e.contains("`axis`") && e.contains("\"z\""),
        "{e}"
    );
}

/// X under a constant force while Y is pushed along its stroke or held; the loop's X deflection
/// and its stiffness at the end.
fn x_with_y(m: &MachineConfig, y_force: f64) -> (f64, f64, f64) {
    let mut rig = Rig::new(m);
    rig.run(2000, |i| match i {
        X => (800.0, true),
        Y => (y_force, true),
        _ => (0.0, true),
    });
    let machine = rig.io.backend().machine();
    let x = machine.state(X);
    (
        x.x1 - x.x2,
        machine.stiffness(X).unwrap(),
        rig.io.backend().truth(Y).unwrap().x2,
    )
}

#[test]
fn the_coupled_stiffness_acts_in_the_loop() {
    let m = robot();
    let AxisPlant::Flexible { plant, .. } = m.machine.axes[X].plant else {
        panic!("X is flexible")
    };
    let (d_held, k_held, y_held) = x_with_y(&m, 0.0);
    let (d_moved, k_moved, y_moved) = x_with_y(&m, 150.0);
    eprintln!(
        "Y held: k_x {k_held:.1} N/m, deflection {d_held:.3e} m; Y at {y_moved:.3} m: k_x \
         {k_moved:.1} N/m, deflection {d_moved:.3e} m"
    );
    assert!(y_held.abs() < 1e-9, "Y held at its start: {y_held}");
    assert!(y_moved > 0.05, "Y pushed along its stroke: {y_moved}");
    // X's stiffness follows Y's load position (Eq. 3), not X's own.
    let expected = plant.stiffness_slope * (y_moved - y_held);
    assert!(
        ((k_moved - k_held) - expected).abs() < 1e-6 * expected.abs(),
        "k moved by {} N/m for Y's {} m: expected {expected}",
        k_moved - k_held,
        y_moved - y_held
    );
    // And X's deflection under the same force differs accordingly.
    assert!(
        (d_moved - d_held).abs() > 1e-3 * d_held.abs(),
        "deflection {d_moved} vs {d_held}"
    );
}

/// 300 ms of a controller pushing every axis, then the process stalls for 600 ms and wakes
/// once: the drives' cycles of the gap run at their own instants. Returns the rig after the
/// stall, the instant of the last command, the wake-up, and each axis's watchdog trip and
/// torque-off instants.
#[allow(clippy::type_complexity)]
fn stall(m: &MachineConfig) -> (Rig, u64, u64, [Option<u64>; 3], [Option<u64>; 3]) {
    let mut rig = Rig::new(m);
    let forces = [1000.0, 500.0, 50.0];
    rig.run(1200, |i| (forces[i], true));
    let last_applied = rig.io.drive(X).last_cmd().applied_ns;
    for i in 0..3 {
        assert_eq!(
            rig.io.drive(i).last_cmd().applied_ns,
            last_applied,
            "one instant"
        );
    }
    rig.drive_events();
    let woke = rig.timing.at(rig.j) + 600_000_000;
    rig.io.sub_tick(
        Tick {
            index: rig.j,
            missed: 0,
            woke_ns: woke,
        },
        &mut rig.commands,
        &mut rig.frames,
    );
    let mut trips = [None; 3];
    let mut off = [None; 3];
    rig.events.drain(|e| match (e.kind, e.axis) {
        (IoEventKind::Drive(Transition::WatchdogTripped), Some(a)) => trips[a] = Some(e.t_ns),
        (IoEventKind::Drive(Transition::TorqueOff), Some(a)) => off[a] = Some(e.t_ns),
        _ => {}
    });
    (rig, last_applied, woke, trips, off)
}

#[test]
fn a_stalled_io_process_leaves_every_drive_to_trip_and_stop_on_time() {
    let m = robot();
    let (rig, last_applied, woke, trips, off) = stall(&m);
    let watchdog = (m.runtime.watchdog_ms * 1e6) as u64;
    for (i, trip) in trips.iter().enumerate() {
        let trip = trip.unwrap_or_else(|| panic!("axis {i} tripped during the stall"));
        // At the drive's first cycle at or after its last command + the watchdog.
        assert!(
            trip >= last_applied + watchdog
                && trip < last_applied + watchdog + rig.timing.sub_period_ns,
            "axis {i} tripped {} ns after its last command",
            trip - last_applied
        );
        let s = rig.io.backend().truth(i).unwrap();
        if i == X {
            // The flexible axis ends its quick stop in torque off; its load still rings on its
            // spring (the quick stop excites it) and pulls the braked motor at about
            // k (x1 - x2) / c_brake.
            let off = off[i].expect("X in torque off during the stall");
            assert!(off < woke);
            assert_eq!(rig.state(i), DriveState::TorqueOff);
            let k = rig.io.backend().machine().stiffness(i).unwrap();
            let pull = (k * (s.x1 - s.x2)).abs() / flexaxis_io::plant::HOLDING_BRAKE;
            assert!(
                s.v1.abs() < 5e-3 + 1.5 * pull,
                "X at rest: {s:?}, pull {pull}"
            );
        } else {
            // A rigid axis's quick stop brakes it down to the drive's velocity step per cycle
            // (quick_stop_decel x the drive period), where it stays: see the ignored test
            // below for why it does not end.
            let step = m.runtime.quick_stop_decel * rig.timing.sub_period_ns as f64 * 1e-9;
            assert!(s.v1.abs() <= 1.5 * step, "axis {i} braked: {s:?}");
            assert!(matches!(
                rig.state(i),
                DriveState::TorqueOff | DriveState::QuickStopping(_)
            ));
        }
    }
    // One frame for the gap, every axis reporting the age of the command its drive held up to
    // its trip.
    let f = *rig.frames.0.last().unwrap();
    assert_eq!(
        f.t_ns,
        rig.timing.at(rig.timing.index_at_or_before(woke) / 4 * 4)
    );
    assert_eq!(f.axis_count, 3);
    for s in f.used() {
        assert!(
            s.held_cmd_age_ns >= watchdog && s.held_cmd_age_ns < watchdog + 5_000_000,
            "held {} ns",
            s.held_cmd_age_ns
        );
    }
    assert_eq!(rig.io.counters().frames_missed, 600);
}

/// A rigid axis braking at `quick_stop_decel` = 10 m/s^2 changes its speed by 2.5 mm/s per
/// 4 kHz drive cycle, more than the 2 mm/s wide standstill window: before the drive detected
/// standstill by the speed's sign change it stepped over the window and chattered around zero
/// (Y at v1 = -1.3 mm/s in QuickStopping(Watchdog) 600 ms after its trip), never reaching
/// torque off and its holding brake.
#[test]
fn a_rigid_axis_s_watchdog_quick_stop_ends_in_torque_off() {
    let m = robot();
    let (rig, _, woke, _, off) = stall(&m);
    for i in [Y, Z] {
        assert!(
            off[i].is_some_and(|t| t < woke),
            "axis {i}: {:?}, {:?}",
            rig.state(i),
            rig.io.backend().truth(i)
        );
    }
}

#[test]
fn frame_faults_act_on_the_whole_machine_frame() {
    let m = robot();
    let names: Vec<&str> = m.machine.axes.iter().map(|a| a.name.as_str()).collect();
    // Frames delayed by 2 ms for the first 10 ms, then repeated for 10 ms; the `axis` of a
    // frame fault does not narrow it.
    let scenario = Scenario::from_toml_str(
        "[[fault]]\nname = \"late\"\nkind = \"frames_delayed\"\nmagnitude = 0.002\n\
         duration_s = 0.01\naxis = \"z\"\nexpect = \"continue\"\n\
         [[fault]]\nname = \"twice\"\nkind = \"frames_repeated\"\nat_s = 0.01\n\
         duration_s = 0.01\nexpect = \"continue\"\n",
    )
    .unwrap();
    let mut rig = Rig::new(&m);
    rig.io
        .set_faults(IoFaults::new(&scenario, StartClock::fixed(EPOCH), 1, &names).unwrap());
    rig.run(120, |_| (0.0, true));
    let frames = &rig.frames.0;
    // 30 sample instants: the 10 delayed ones come out 2 ms late, the 10 repeated ones twice.
    assert_eq!(frames.len(), 40);
    assert_eq!(rig.io.counters().frames_published, 40);
    for f in frames {
        assert_eq!(f.axis_count, 3);
        for s in f.used() {
            assert_eq!(
                (s.seq, s.t_ns),
                (f.seq, f.t_ns),
                "one instant for every axis"
            );
        }
    }
    // The first frame (t_0) published when the loop reaches t_0 + 2 ms, after nothing else; the
    // last delayed one (t = 9 ms, out at 11 ms) after the first repeated one (10 ms).
    assert_eq!(frames[0].seq, 1);
    assert_eq!(frames[0].t_ns, EPOCH);
    let seqs: Vec<u64> = frames.iter().map(|f| f.seq).collect();
    assert_eq!(&seqs[..13], &[1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 11, 10, 12]);
    assert_eq!(&seqs[30..], &[21, 22, 23, 24, 25, 26, 27, 28, 29, 30]);
}

#[test]
fn a_loop_needs_one_drive_and_one_limits_per_axis() {
    let m = robot();
    let timing = Timing::for_machine(&m.machine, &m.runtime, EPOCH);
    let backend = || simulated_machine_backend(&m.machine, 0.0).unwrap();
    let two = machine_limits(&m.machine)[..2].to_vec();
    let e = IoLoop::for_machine(backend(), &m.machine, &m.runtime, &two, timing, None, None)
        .err()
        .unwrap();
    assert_eq!(
        e,
        flexaxis_io::io_loop::IoLoopError::Mismatch {
            axes: 3,
            given: 2,
            what: "axis limits"
        }
    );
    let one = vec![flexaxis_io::io_loop::AxisDrive {
        name: "x".into(),
        drive: flexaxis_io::drive_logic::DriveLogic::new(
            flexaxis_io::drive_logic::DriveLogicParams::for_axis(
                &m.runtime,
                &m.machine.axes[0].plant,
            ),
        ),
        limits: machine_limits(&m.machine)[0],
    }];
    let e = IoLoop::new(backend(), one, timing, None, None)
        .err()
        .unwrap();
    assert!(e.to_string().contains("3 axes but 1 axis drives"), "{e}");
}
