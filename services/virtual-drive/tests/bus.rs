//! The robot's virtual bus driven by a master built by hand (no socket, no root): the devices
//! the run names, refusals of a bus that cannot be built, the drive walked to Operation
//! enabled moving its axis as the plant's closed form says, the sync-manager watchdog stopping
//! the axis at the quick-stop deceleration, the terminal's channels, the fault switches.

mod common;

use common::{robot_run, HandMaster, MS, T0};
use flexaxis_cia402::master::{Goal, Sequencer, SequencerLimits};
use flexaxis_cia402::objects::index;
use flexaxis_cia402::words::statusword as sw;
use flexaxis_cia402::{AnalogScaling, State};
use flexaxis_esc::coe::{analog, PdoDirection};
use flexaxis_esc::{AlState, AlStatusCode};
use flexaxis_virtual_drive::bus::{BusError, DeviceRole, Disposition, DropReason};
use flexaxis_virtual_drive::terminal::{STATUS_ERROR, STATUS_OVERRANGE};
use flexaxis_virtual_drive::{VirtualBus, SM_WATCHDOG_ERROR_CODE};
use ipc_types::ethercat::{Name, VIRTUAL_ACCEL_SCALE, VIRTUAL_LASER_SCALE};

const X: usize = 0;
const Y: usize = 1;
const Z: usize = 2;

/// Outputs of axis `axis`'s drive through its dictionary's current RxPDO layout.
fn drive_outputs(
    bus: &VirtualBus,
    axis: usize,
    controlword: u16,
    mode: i8,
    torque: i16,
) -> Vec<u8> {
    let server = bus.servo(axis).unwrap().coe().lock();
    let mut dictionary = server.dictionary().clone();
    let layout = dictionary.process_data_layout(PdoDirection::Rx).unwrap();
    dictionary.set(index::CONTROLWORD, 0, controlword).unwrap();
    dictionary.set(index::MODES_OF_OPERATION, 0, mode).unwrap();
    dictionary.set(index::TARGET_TORQUE, 0, torque).unwrap();
    let mut out = vec![0; layout.byte_length()];
    dictionary.write_process_data(&layout, &mut out).unwrap();
    out
}

/// (statusword, position actual, error code) of axis `axis`'s drive's inputs.
fn drive_inputs(bus: &VirtualBus, axis: usize, inputs: &[u8]) -> (u16, i32, u16) {
    let server = bus.servo(axis).unwrap().coe().lock();
    let mut dictionary = server.dictionary().clone();
    let layout = dictionary.process_data_layout(PdoDirection::Tx).unwrap();
    dictionary.read_process_data(&layout, inputs).unwrap();
    (
        dictionary.get(index::STATUSWORD, 0).unwrap(),
        dictionary.get(index::POSITION_ACTUAL_VALUE, 0).unwrap(),
        dictionary.get(index::ERROR_CODE, 0).unwrap(),
    )
}

fn drive_position(bus: &VirtualBus, axis: usize) -> usize {
    bus.roles()
        .iter()
        .position(|r| *r == DeviceRole::ServoDrive { axis })
        .unwrap()
}

/// Cycles at 1 ms with axis `axis`'s drive walked by the master's sequencer to Operation
/// enabled, the others left at 0; returns the cycles it took.
fn enable(bus: &mut VirtualBus, master: &mut HandMaster, axis: usize) -> usize {
    let position = drive_position(bus, axis);
    let mut sequencer = Sequencer::new(Goal::OperationEnabled, SequencerLimits::default());
    let mut statusword = 0;
    for cycle in 0..50 {
        let step = sequencer.step(statusword).unwrap();
        if step.reached {
            return cycle;
        }
        let mut outputs = vec![Vec::new(); master.images.len()];
        outputs[position] = drive_outputs(bus, axis, step.controlword, 10, 0);
        master.now_ns += MS;
        let (_, inputs, _) = master.cycle(bus, &outputs);
        statusword = drive_inputs(bus, axis, &inputs[position]).0;
    }
    panic!("axis {axis} not enabled in 50 cycles (statusword {statusword:#06x})");
}

#[test]
fn the_robot_run_puts_a_drive_and_a_terminal_per_axis_on_the_ring() {
    let run = robot_run("vd0");
    let bus = VirtualBus::from_run(&run, T0).unwrap();
    assert_eq!(
        bus.roles(),
        [
            DeviceRole::ServoDrive { axis: X },
            DeviceRole::AnalogTerminal,
            DeviceRole::ServoDrive { axis: Y },
            DeviceRole::AnalogTerminal,
            DeviceRole::ServoDrive { axis: Z },
            DeviceRole::AnalogTerminal,
        ]
    );
    for (axis, io) in run.io.axes.iter().enumerate() {
        let rated: u32 = bus
            .servo(axis)
            .unwrap()
            .coe()
            .lock()
            .dictionary()
            .get(index::RATED_TORQUE, 0)
            .unwrap();
        assert_eq!(rated, (io.drive.rated_torque * 1000.0).round() as u32);
        let terminal = bus.terminal(2 * axis + 1).unwrap();
        let [accel, laser] = terminal.channels();
        assert_eq!(accel.unwrap().axis, axis);
        assert_eq!(accel.unwrap().scaling.scale(), VIRTUAL_ACCEL_SCALE);
        assert_eq!(laser.unwrap().scaling.scale(), VIRTUAL_LASER_SCALE);
        assert_eq!(
            laser.unwrap().scaling.offset(),
            run.machine.path.target[axis]
        );
    }
    for position in 0..6 {
        assert_eq!(bus.device(position).unwrap().al_state(), AlState::Init);
    }
}

#[test]
fn a_bus_with_a_gap_a_conflict_a_name_or_a_missing_channel_is_refused() {
    let run = robot_run("vd0");
    let mut gap = run.clone();
    gap.io.axes[Z].drive.position = Some(7);
    match VirtualBus::from_run(&gap, T0) {
        Err(BusError::PositionGap { missing, highest }) => assert_eq!((missing, highest), (4, 7)),
        other => panic!("{other:?}"),
    }
    let mut conflict = run.clone();
    conflict.io.axes[Y].drive.position = Some(1);
    let e = VirtualBus::from_run(&conflict, T0).unwrap_err();
    assert!(
        matches!(&e, BusError::PositionConflict { position: 1, axis, .. } if axis == "x"),
        "{e:?}"
    );
    assert!(e.to_string().contains("ring position 1"), "{e}");
    let mut named = run.clone();
    named.io.axes[X].drive.position = None;
    named.io.axes[X].drive.subdevice = Some(Name::new("AKD").unwrap());
    let e = VirtualBus::from_run(&named, T0).unwrap_err();
    assert!(
        matches!(
            &e,
            BusError::NamedSubDevice {
                key: "drive.subdevice",
                ..
            }
        ),
        "{e:?}"
    );
    let mut channel = run.clone();
    channel.io.axes[Y].sensors.laser.as_mut().unwrap().channel = 2;
    let e = VirtualBus::from_run(&channel, T0).unwrap_err();
    assert!(
        matches!(&e, BusError::ChannelOutOfRange { channel: 2, .. }),
        "{e:?}"
    );
    assert!(e.to_string().contains("channels 0..2"), "{e}");
}

#[test]
fn a_drive_walked_to_operation_enabled_moves_its_axis_as_the_plant_says() {
    let run = robot_run("vd0");
    let mut bus = VirtualBus::from_run(&run, T0).unwrap();
    let mut master = HandMaster::new();
    master.bring_to_op(&mut bus, 1000);
    let cycles = enable(&mut bus, &mut master, Y);
    // Three transitions, each seen in the statusword of the frame after its controlword.
    assert!(cycles <= 10, "{cycles} cycles");
    assert_eq!(bus.servo(Y).unwrap().state(), State::OperationEnabled);
    assert_eq!(bus.servo(X).unwrap().state(), State::SwitchOnDisabled);

    // The rigid Y axis under a constant force F from the frame that carried it on:
    // x(t) = x0 + (F / c) (t - (m / c) (1 - exp(-c t / m))).
    let io = &run.io.axes[Y].drive;
    let per_mille: i16 = 100;
    let force = f64::from(per_mille) * io.rated_torque * io.force_constant / 1000.0;
    let (m, c) = (120.0, 50.0);
    let position = drive_position(&bus, Y);
    let x0 = bus.truth(Y).unwrap().x1;
    let mut outputs = vec![Vec::new(); master.images.len()];
    outputs[position] = drive_outputs(&bus, Y, 0x000F, 10, per_mille);
    master.now_ns += MS;
    master.cycle(&mut bus, &outputs);
    let started = master.now_ns;
    let mut reported = 0;
    for _ in 0..150 {
        master.now_ns += MS;
        let (disposition, inputs, wkc) = master.cycle(&mut bus, &outputs);
        assert_eq!(disposition, Disposition::Answer);
        assert_eq!(wkc, master.expected_wkc());
        let (statusword, counts, error_code) = drive_inputs(&bus, Y, &inputs[position]);
        assert_eq!(
            statusword & 0x6F,
            0x27,
            "Operation enabled: {statusword:#06x}"
        );
        assert_eq!(error_code, 0);
        reported = counts;
    }
    let t = (master.now_ns - started) as f64 * 1e-9;
    let expected = x0 + force / c * (t - m / c * (1.0 - (-c * t / m).exp()));
    let x1 = bus.truth(Y).unwrap().x1;
    assert!(
        (x1 - expected).abs() < 1e-6,
        "x1 {x1} m after {t} s, closed form {expected} m"
    );
    // The position actual of the last frame: x1 there, 1 um per count (the encoder's
    // resolution, so the count is exact).
    let at_last_frame = bus.readings()[Y].x1;
    assert_eq!(
        reported,
        (at_last_frame * io.counts_per_metre).round() as i32
    );
    assert!(x1 > 0.05, "moved {x1} m");
    assert_eq!(bus.truth(X).unwrap().x1, 0.0, "X stays where it was");
}

#[test]
fn the_watchdog_faults_the_drive_and_the_axis_stops_at_the_quick_stop_deceleration() {
    let run = robot_run("vd0");
    let decel = run.runtime.quick_stop_decel;
    let mut bus = VirtualBus::from_run(&run, T0).unwrap();
    let mut master = HandMaster::new();
    // 200 ticks of 100 us: a 20 ms sync-manager watchdog.
    master.bring_to_op(&mut bus, 200);
    enable(&mut bus, &mut master, Y);
    let position = drive_position(&bus, Y);
    let mut outputs = vec![Vec::new(); master.images.len()];
    outputs[position] = drive_outputs(&bus, Y, 0x000F, 10, 50);
    while bus.truth(Y).unwrap().v1 < 0.5 {
        master.now_ns += MS;
        master.cycle(&mut bus, &outputs);
    }
    // The master freezes: only time passes, polled every 250 us as the server does.
    let last_frame = master.now_ns;
    let mut now = last_frame;
    let (fault_at, x_fault, v0) = loop {
        now += 250_000;
        bus.poll(now);
        if bus.servo(Y).unwrap().state() == State::FaultReactionActive {
            let s = bus.truth(Y).unwrap();
            break (now, s.x1, s.v1);
        }
        assert!(
            now - last_frame < 100 * MS,
            "no fault 100 ms after the last frame"
        );
    };
    let waited = fault_at - last_frame;
    assert!(
        (20 * MS..=20 * MS + 250_000).contains(&waited),
        "fault {waited} ns after the last frame, the watchdog is 20 ms"
    );
    let device = bus.device(position).unwrap();
    assert!(device.watchdog_expired());
    assert_eq!(device.al_state(), AlState::SafeOp);
    assert_eq!(device.al_status_code(), AlStatusCode::SYNC_MANAGER_WATCHDOG);
    while bus.servo(Y).unwrap().state() != State::Fault {
        now += 250_000;
        bus.poll(now);
        assert!(now - fault_at < 1_000 * MS, "no standstill within 1 s");
    }
    // The brake holds it there.
    for _ in 0..400 {
        now += 250_000;
        bus.poll(now);
    }
    let drive = bus.servo(Y).unwrap();
    assert_eq!(drive.error_code(), SM_WATCHDOG_ERROR_CODE);
    assert!(drive.statusword() & sw::FAULT != 0);
    assert_eq!(drive.output().force, 0.0);
    assert!(drive.output().holding_brake);
    let end = bus.truth(Y).unwrap();
    assert!(end.v1.abs() < 1e-3, "v1 {} m/s at rest", end.v1);
    // Braking force F = m a on the mass with viscous friction c: the exact distance is
    // (m / c) (v0 - (F / c) ln(1 + c v0 / F)); without friction v0^2 / (2 a). Friction
    // adds at most c v0 / m = 0.2 m/s^2 to the 10 m/s^2 here, so the distance is at most
    // about 2 % shorter than v0^2 / (2 a); the stop ends at the speed's sign change within
    // one poll (a 250 us step is 2.5 mm/s, some um of travel).
    let distance = end.x1 - x_fault;
    let (m, c) = (120.0, 50.0);
    let force = m * decel;
    let exact = m / c * (v0 - force / c * (1.0 + c * v0 / force).ln());
    let frictionless = v0 * v0 / (2.0 * decel);
    assert!(
        (distance - exact).abs() < 0.005 * exact,
        "stopped in {distance} m from {v0} m/s, exact {exact} m"
    );
    assert!(
        distance <= frictionless * 1.005 && distance >= frictionless * 0.97,
        "stopped in {distance} m, v0^2/(2a) = {frictionless} m"
    );
}

#[test]
fn the_terminals_carry_each_axis_accelerometer_and_laser() {
    let run = robot_run("vd0");
    let mut bus = VirtualBus::from_run(&run, T0).unwrap();
    let mut master = HandMaster::new();
    master.bring_to_op(&mut bus, 1000);
    master.now_ns += MS;
    let (_, inputs, _) = master.cycle(&mut bus, &vec![Vec::new(); master.images.len()]);
    let readings = bus.readings().to_vec();
    for axis in [X, Y, Z] {
        let position = 2 * axis + 1;
        let server = bus.terminal(position).unwrap().coe().lock();
        let mut dictionary = server.dictionary().clone();
        let layout = dictionary.process_data_layout(PdoDirection::Tx).unwrap();
        dictionary
            .read_process_data(&layout, &inputs[position])
            .unwrap();
        let status = |object| dictionary.get::<u16>(object, analog::STATUS).unwrap();
        let value = |object| dictionary.get::<i16>(object, analog::VALUE).unwrap();
        let accel = AnalogScaling::new(VIRTUAL_ACCEL_SCALE, 0.0).unwrap();
        assert_eq!(value(analog::ACCELEROMETER), accel.raw(readings[axis].a2).0);
        assert_eq!(status(analog::ACCELEROMETER), 0);
        let laser = AnalogScaling::new(VIRTUAL_LASER_SCALE, run.machine.path.target[axis]).unwrap();
        match readings[axis].laser {
            Some(x2) => {
                assert_eq!(value(analog::LASER), laser.raw(x2).0, "axis {axis}");
                assert_eq!(status(analog::LASER), 0);
                assert!((laser.value(value(analog::LASER)) - x2).abs() <= VIRTUAL_LASER_SCALE);
            }
            None => {
                assert_eq!(value(analog::LASER), i16::MAX, "axis {axis}");
                assert_eq!(status(analog::LASER), STATUS_OVERRANGE | STATUS_ERROR);
            }
        }
    }
    // X and Y start outside their laser windows (centred on their targets), Z sits on its
    // target: both cases are covered.
    assert!(readings[X].laser.is_none() && readings[Z].laser.is_some());
}

#[test]
fn the_fault_switches_drop_pull_corrupt_and_fault_and_count_it() {
    let run = robot_run("vd0");
    let mut bus = VirtualBus::from_run(&run, T0).unwrap();
    let mut master = HandMaster::new();
    master.bring_to_op(&mut bus, 1000);
    enable(&mut bus, &mut master, X);
    let idle = vec![Vec::new(); master.images.len()];
    let mut outputs = idle.clone();
    outputs[0] = drive_outputs(&bus, X, 0x000F, 10, 0);
    let cycle = |bus: &mut VirtualBus, master: &mut HandMaster| {
        master.now_ns += MS;
        master.cycle(bus, &outputs)
    };

    bus.drop_next_frames(2);
    assert_eq!(
        cycle(&mut bus, &mut master).0,
        Disposition::Dropped(DropReason::Lost)
    );
    assert_eq!(
        cycle(&mut bus, &mut master).0,
        Disposition::Dropped(DropReason::Lost)
    );
    assert_eq!(cycle(&mut bus, &mut master).0, Disposition::Answer);

    bus.pull_cable(master.now_ns, 5 * MS);
    assert!(bus.cable_pulled(master.now_ns));
    let mut swallowed = 0;
    while cycle(&mut bus, &mut master).0 == Disposition::Dropped(DropReason::CablePulled) {
        swallowed += 1;
    }
    assert_eq!(swallowed, 4, "frames at +1..+4 ms of a 5 ms pull");

    bus.corrupt_next_working_counters(1);
    let (_, _, wkc) = cycle(&mut bus, &mut master);
    assert_eq!(wkc, master.expected_wkc() + 1);
    let (_, _, wkc) = cycle(&mut bus, &mut master);
    assert_eq!(wkc, master.expected_wkc());

    bus.raise_drive_fault(X, 0x5530, master.now_ns).unwrap();
    let (_, inputs, _) = cycle(&mut bus, &mut master);
    let (statusword, _, error_code) = drive_inputs(&bus, X, &inputs[0]);
    assert!(statusword & sw::FAULT != 0, "{statusword:#06x}");
    assert_eq!(error_code, 0x5530);
    assert!(matches!(
        bus.raise_drive_fault(7, 1, master.now_ns),
        Err(BusError::NoSuchAxis { axis: 7, axes: 3 })
    ));

    let counters = bus.fault_counters();
    assert_eq!(counters.frames_lost, 2);
    assert_eq!(counters.cable_pulls, 1);
    assert_eq!(counters.frames_dropped_cable_pulled, 4);
    assert_eq!(counters.working_counters_corrupted, 1);
    assert_eq!(counters.drive_faults_raised, 1);
    let summary = bus.summary();
    assert_eq!(summary.faults, counters);
    let json = serde_json::to_value(&summary).unwrap();
    assert_eq!(json["devices"][0]["kind"], "servo_drive");
    assert_eq!(json["devices"][0]["error_code"], 0x5530);
}

/// The fault campaign's wire faults, thrown by their scenario at their onsets after the
/// first move's start: each switch fires once, at the first frame or poll at or after its
/// onset; the faults of other sites are not the wire's; the drive's state changes are
/// recorded with their time and error code, and the summary reads back.
#[test]
fn a_scenarios_wire_faults_fire_at_their_onsets_and_the_drives_changes_are_recorded() {
    use flexaxis_virtual_drive::bus::BusSummary;
    use flexaxis_virtual_drive::faults::WireFaults;
    use ipc_types::faults::{Scenario, StartClock};

    let run = robot_run("vd0");
    let mut bus = VirtualBus::from_run(&run, T0).unwrap();
    let mut master = HandMaster::new();
    master.bring_to_op(&mut bus, 1000);
    enable(&mut bus, &mut master, Y);
    let start = master.now_ns;
    let scenario = Scenario::from_toml_str(
        r#"
        [[fault]]
        name = "pull"
        kind = "cable_pulled"
        at_s = 0.010
        duration_s = 0.005
        expect = "drive_quick_stop"
        [[fault]]
        name = "lose"
        kind = "frames_lost"
        at_s = 0.020
        magnitude = 2
        expect = "degrade"
        [[fault]]
        name = "wkc"
        kind = "working_counter_error"
        at_s = 0.030
        magnitude = 1
        expect = "degrade"
        [[fault]]
        name = "trip"
        kind = "drive_fault"
        at_s = 0.040
        magnitude = 21808
        expect = "fault"
        axis = "y"
        [[fault]]
        name = "not_the_wires"
        kind = "accel_stuck"
        at_s = 0.001
        expect = "degrade"
        "#,
    )
    .unwrap();
    let names: Vec<&str> = run.names().collect();
    let mut faults = WireFaults::new(&scenario, StartClock::fixed(start), &names).unwrap();
    let mut outputs = vec![Vec::new(); master.images.len()];
    outputs[drive_position(&bus, Y)] = drive_outputs(&bus, Y, 0x000F, 10, 0);
    let mut dispositions = Vec::new();
    let mut wkcs = Vec::new();
    while master.now_ns < start + 45 * MS {
        master.now_ns += MS;
        faults.throw_due(&mut bus, master.now_ns);
        let (d, _, wkc) = master.cycle(&mut bus, &outputs);
        dispositions.push((master.now_ns - start, d));
        wkcs.push((master.now_ns - start, wkc));
    }
    let thrown = faults.thrown();
    let kinds: Vec<&str> = thrown.iter().map(|t| t.kind.as_str()).collect();
    assert_eq!(
        kinds,
        [
            "cable_pulled",
            "frames_lost",
            "working_counter_error",
            "drive_fault"
        ]
    );
    for (t, at_ms) in thrown.iter().zip([10, 20, 30, 40]) {
        assert_eq!(t.at_ns - start, at_ms * MS, "{}", t.name);
        assert_eq!(t.result, "ok", "{}", t.name);
    }
    let dropped = |reason| {
        dispositions
            .iter()
            .filter(|(_, d)| *d == Disposition::Dropped(reason))
            .map(|(t, _)| t / MS)
            .collect::<Vec<_>>()
    };
    assert_eq!(dropped(DropReason::CablePulled), [10, 11, 12, 13, 14]);
    assert_eq!(dropped(DropReason::Lost), [20, 21]);
    let wrong: Vec<u64> = wkcs
        .iter()
        .filter(|(t, wkc)| *wkc != master.expected_wkc() && !(10..15).contains(&(t / MS)))
        .filter(|(t, _)| !(20..22).contains(&(t / MS)))
        .map(|(t, _)| t / MS)
        .collect();
    assert_eq!(wrong, [30]);

    let summary = bus.summary();
    let y_fault: Vec<_> = summary
        .transitions
        .iter()
        .filter(|t| t.axis == Y && t.is_fault())
        .collect();
    assert_eq!(y_fault.len(), 1, "{:?}", summary.transitions);
    assert!(y_fault[0].is_fault_with(0x5530));
    assert_eq!(y_fault[0].at_ns - start, 40 * MS);
    assert_eq!(y_fault[0].from, State::OperationEnabled.name());
    // Enabling walked the drive through the standard's states, then the fault, recorded in
    // order.
    let y_states: Vec<&str> = summary
        .transitions
        .iter()
        .filter(|t| t.axis == Y)
        .map(|t| t.to.as_str())
        .collect();
    let expected = [
        State::SwitchOnDisabled,
        State::ReadyToSwitchOn,
        State::SwitchedOn,
        State::OperationEnabled,
        State::FaultReactionActive,
        State::Fault,
    ]
    .map(State::name);
    assert_eq!(y_states, expected);
    assert!(summary
        .transitions
        .windows(2)
        .all(|w| w[0].at_ns <= w[1].at_ns));
    let back: BusSummary = serde_json::from_str(&serde_json::to_string(&summary).unwrap()).unwrap();
    assert_eq!(back, summary);
}
