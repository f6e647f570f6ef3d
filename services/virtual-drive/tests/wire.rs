//! As root: ethercrab (through `flexaxis_io`'s `Session`) on one end of a veth pair, the
//! virtual drive's server on the other. The robot's bus reaches OP with the PDOs assigned by
//! SDO, the drives report the rated torque, the master's sequencer enables every drive, a
//! target torque moves X; the master freezes and X's drive watchdog stops the axis while the
//! virtual drive runs on. A wrong SDO fails with its abort code. The AKD's real SII image
//! reaches OP. Not root: skipped with the reason printed; the robot bus's scenario also runs
//! without root, ethercrab meeting the bus through an in-process wire.

mod common;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::robot_run;
use flexaxis_cia402::master::{Goal, Sequencer, SequencerLimits};
use flexaxis_cia402::objects::{index, SdoValue, SdoWrite, PDO_CONFIGURATION};
use flexaxis_cia402::{RxPdo, State, TxPdo};
use flexaxis_esc::coe::ObjectDictionary;
use flexaxis_esc::frame::pad_to_minimum;
use flexaxis_esc::sii::SiiImage;
use flexaxis_esc::{AlState, Chain};
use flexaxis_io::ethercat::session::{
    Session, SessionConfig, SessionError, SubDeviceSetup, Transport, Wire,
};
use flexaxis_virtual_drive::link::{require_root, VethPair};
use flexaxis_virtual_drive::raw_socket::RawSocket;
use flexaxis_virtual_drive::server::{monotonic_ns, serve, FrameEndpoint, ServeOptions};
use flexaxis_virtual_drive::shared_coe::subdevice_with_coe;
use flexaxis_virtual_drive::{Disposition, VirtualBus, SM_WATCHDOG_ERROR_CODE};
use ipc_types::run::RunDescription;

const X: usize = 0;
const CYCLE: Duration = Duration::from_millis(1);
/// The drives' sync-manager watchdog, the command watchdog the master sets.
const SM_WATCHDOG: Duration = Duration::from_millis(20);

/// Sets the server's stop flag when dropped, also while a failing test unwinds, so the scope
/// that joins the server thread ends.
struct StopOnDrop<'a>(&'a AtomicBool);

impl Drop for StopOnDrop<'_> {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

fn percentile(sorted: &[u64], p: f64) -> u64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// The drives' setup: CST mode, the flexaxis PDO mapping; rated torque read back.
fn drive_setup(position: usize) -> SubDeviceSetup {
    let mut writes = vec![SdoWrite {
        index: index::MODES_OF_OPERATION,
        subindex: 0,
        value: SdoValue::U8(10),
    }];
    writes.extend_from_slice(&PDO_CONFIGURATION);
    SubDeviceSetup {
        position,
        writes,
        reads: vec![(index::RATED_TORQUE, 0)],
    }
}

/// Runs `master` against `endpoint` served on a fresh veth pair.
fn on_the_wire<E: FrameEndpoint + Send>(endpoint: &Mutex<E>, master: impl FnOnce(&str) + Send) {
    let pair = VethPair::create().expect("veth pair");
    let socket = RawSocket::open(pair.drive()).expect("raw socket on the drive end");
    let stop = AtomicBool::new(false);
    std::thread::scope(|s| {
        let _stop = StopOnDrop(&stop);
        let server = s.spawn(|| serve(endpoint, &socket, &stop, &ServeOptions::default()));
        master(pair.master());
        stop.store(true, Ordering::Relaxed);
        let summary = server.join().expect("server thread").expect("server");
        eprintln!("server: {:?}", summary.counters);
        assert_eq!(summary.counters.malformed, 0);
        assert!(summary.counters.answered > 0);
    });
}

const DRIVES: [usize; 3] = [0, 2, 4];

/// The master's cyclic side: each drive's sequencer, CST outputs, one exchange per 1 ms
/// deadline; X gets the target torque.
struct CyclicMaster<'s> {
    session: &'s Session,
    sequencers: Vec<Sequencer>,
    deadline: Instant,
    round_trips: Vec<u64>,
    exchange_errors: u64,
}

impl<'s> CyclicMaster<'s> {
    fn new(session: &'s Session) -> Self {
        Self {
            session,
            sequencers: DRIVES
                .iter()
                .map(|_| Sequencer::new(Goal::OperationEnabled, SequencerLimits::default()))
                .collect(),
            deadline: Instant::now(),
            round_trips: Vec::new(),
            exchange_errors: 0,
        }
    }

    /// One cycle: the inputs of the last exchange, the outputs for them, an exchange.
    fn cycle(&mut self, torque_x: i16) -> [TxPdo; 3] {
        let mut inputs = [TxPdo::default(); 3];
        let mut buf = [0u8; TxPdo::SIZE];
        for (axis, &position) in DRIVES.iter().enumerate() {
            self.session.read_inputs(position, &mut buf);
            inputs[axis] = TxPdo::decode(&buf).unwrap();
            let step = self.sequencers[axis].step(inputs[axis].statusword);
            let rx = RxPdo {
                controlword: step.map_or(0x0002, |s| s.controlword),
                modes_of_operation: 10,
                target_torque: if axis == X { torque_x } else { 0 },
            };
            let mut out = [0u8; RxPdo::SIZE];
            rx.encode(&mut out).unwrap();
            self.session.write_outputs(position, &out);
        }
        match self.session.exchange() {
            Ok(exchange) => self.round_trips.push(exchange.round_trip_ns),
            Err(_) => self.exchange_errors += 1,
        }
        self.deadline += CYCLE;
        match self.deadline.checked_duration_since(Instant::now()) {
            Some(wait) => std::thread::sleep(wait),
            None => self.deadline = Instant::now(),
        }
        inputs
    }

    /// Cycles until every drive shows Operation enabled (at most 200).
    fn enable_all(&mut self) {
        for _ in 0..200 {
            let inputs = self.cycle(0);
            let enabled =
                |i: &TxPdo| State::from_statusword(i.statusword) == Some(State::OperationEnabled);
            if inputs.iter().all(enabled) {
                return;
            }
        }
        panic!("not every drive in Operation enabled within 200 cycles");
    }
}

/// The robot's bus open in OP with the drives set up, or the test's failure.
fn open_robot_bus(interface: &str, transport: Transport) -> Session {
    Session::open(SessionConfig {
        interface: interface.to_string(),
        transport,
        watchdog: Some(SM_WATCHDOG),
        // Resent twice: a loaded host may hold an answer past one timeout.
        pdu_timeout: Duration::from_millis(50),
        pdu_retries: 2,
        setups: DRIVES.iter().map(|&p| drive_setup(p)).collect(),
    })
    .expect("the bus reaches OP")
}

/// The robot bus through `transport`: OP with the PDOs by SDO, the rated torque read back,
/// every drive enabled, X moved by its target torque; then the master freezes and X's drive
/// watchdog stops it while the bus's machine runs on.
fn robot_bus_scenario(
    run: &RunDescription,
    bus: &Mutex<VirtualBus>,
    interface: &str,
    transport: Transport,
) {
    let lock = || bus.lock().unwrap();
    let session = open_robot_bus(interface, transport);
    let found = session.subdevices();
    assert_eq!(found.len(), 6);
    for (axis, &position) in DRIVES.iter().enumerate() {
        let sub = &found[position];
        assert_eq!(
            (sub.outputs, sub.inputs),
            (RxPdo::SIZE, TxPdo::SIZE),
            "{sub:?}"
        );
        let rated = (run.io.axes[axis].drive.rated_torque * 1000.0).round() as u32;
        assert_eq!(sub.read_back, [(index::RATED_TORQUE, 0, rated)]);
        assert_eq!(
            found[position + 1].inputs,
            8,
            "terminal: two channels of status + value"
        );
    }
    for position in 0..6 {
        assert_eq!(lock().device(position).unwrap().al_state(), AlState::Op);
    }

    let mut master = CyclicMaster::new(&session);
    master.enable_all();
    master.round_trips.clear();

    let x0 = lock().truth(X).unwrap().x1;
    let mut last = TxPdo::default();
    for _ in 0..300 {
        last = master.cycle(300)[X];
    }
    assert_eq!(master.exchange_errors, 0);
    let round_trips = &mut master.round_trips;
    let moved = lock().truth(X).unwrap().x1 - x0;
    assert!(moved > 0.01, "X moved {moved} m under 300 per mille");
    assert_eq!(
        State::from_statusword(last.statusword),
        Some(State::OperationEnabled)
    );
    let reported = last.position_actual as f64 / run.io.axes[X].drive.counts_per_metre;
    let x1 = lock().truth(X).unwrap().x1;
    assert!(
        (reported - x1).abs() < 0.01,
        "position actual {reported} m, x1 {x1} m (one cycle apart)"
    );
    round_trips.sort_unstable();
    eprintln!(
        "exchange round trip ({interface}): p50 {} us, p99 {} us, max {} us over {} cycles",
        percentile(round_trips, 0.5) / 1000,
        percentile(round_trips, 0.99) / 1000,
        round_trips.last().unwrap() / 1000,
        round_trips.len()
    );

    // The master freezes mid-move.
    let frozen = Instant::now();
    let t_frozen = lock().machine_time();
    let v_frozen = lock().truth(X).unwrap().v1;
    assert!(
        v_frozen > 0.05,
        "X moving at {v_frozen} m/s when the master froze"
    );
    while lock().servo(X).unwrap().state() == State::OperationEnabled {
        assert!(
            frozen.elapsed() < Duration::from_secs(5),
            "X's drive never left Operation enabled"
        );
        std::thread::sleep(Duration::from_micros(200));
    }
    let reaction_after = frozen.elapsed();
    while lock().servo(X).unwrap().state() != State::Fault {
        assert!(
            frozen.elapsed() < Duration::from_secs(5),
            "X's drive did not fault"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    let faulted_after = frozen.elapsed();
    std::thread::sleep(Duration::from_millis(300));
    let guard = lock();
    let drive = guard.servo(X).unwrap();
    assert_eq!(drive.error_code(), SM_WATCHDOG_ERROR_CODE);
    assert!(drive.output().holding_brake && drive.output().force == 0.0);
    // The holding brake is viscous (flexaxis_io's HOLDING_BRAKE, 5e4 N s/m): the load
    // swinging on X's spring drags the braked motor at a few mm/s at most.
    let v = guard.truth(X).unwrap().v1;
    assert!(v.abs() < 1e-2, "X's motor at {v} m/s after the stop");
    assert!(
        guard.machine_time() - t_frozen > 0.3,
        "the machine runs on its own clock"
    );
    eprintln!(
        "master frozen at {v_frozen:.3} m/s: X's fault reaction after {} ms (SM watchdog \
         20 ms), in Fault after {} ms, 0x603F = {:#06x}",
        reaction_after.as_millis(),
        faulted_after.as_millis(),
        drive.error_code()
    );
    drop(guard);
    if let Err(e) = session.close() {
        eprintln!("closing after the watchdog: {e}");
    }
}

#[test]
fn ethercrab_runs_the_robot_bus_and_the_drive_watchdog_stops_x_when_the_master_freezes() {
    if let Err(e) = require_root() {
        eprintln!("SKIPPED (not root): ethercrab against the virtual bus over veth: {e}");
        return;
    }
    let run = robot_run("placeholder");
    let bus = Mutex::new(VirtualBus::from_run(&run, monotonic_ns()).unwrap());
    on_the_wire(&bus, |interface| {
        robot_bus_scenario(&run, &bus, interface, Transport::RawSocket)
    });
}

/// No root needed: the frames go from ethercrab to the bus through a closure in this
/// process (`Transport::InProcess`), a thread polls the bus as the server would.
#[test]
fn ethercrab_in_process_runs_the_robot_bus_and_the_drive_watchdog_stops_x() {
    let run = robot_run("placeholder");
    let bus = Arc::new(Mutex::new(
        VirtualBus::from_run(&run, monotonic_ns()).unwrap(),
    ));
    let stop = AtomicBool::new(false);
    std::thread::scope(|s| {
        let _stop = StopOnDrop(&stop);
        s.spawn(|| {
            while !stop.load(Ordering::Relaxed) {
                bus.lock().unwrap().poll(monotonic_ns());
                std::thread::sleep(Duration::from_micros(250));
            }
        });
        let wire_bus = Arc::clone(&bus);
        let wire: Wire = Box::new(move |frame: &mut Vec<u8>| {
            let disposition = wire_bus.lock().unwrap().process(frame, monotonic_ns());
            pad_to_minimum(frame);
            disposition == Disposition::Answer
        });
        robot_bus_scenario(&run, &bus, "in-process", Transport::InProcess(wire));
    });
}

#[test]
fn a_wrong_sdo_download_is_refused_with_its_abort_code() {
    if let Err(e) = require_root() {
        eprintln!("SKIPPED (not root): wrong SDO over veth: {e}");
        return;
    }
    let run = robot_run("placeholder");
    let bus = Mutex::new(VirtualBus::from_run(&run, monotonic_ns()).unwrap());
    on_the_wire(&bus, |interface| {
        let mut setup = drive_setup(0);
        // 0x6076 is a u32: a one-byte download has the wrong size.
        setup.writes = vec![SdoWrite {
            index: index::RATED_TORQUE,
            subindex: 0,
            value: SdoValue::U8(1),
        }];
        let e = Session::open(SessionConfig {
            interface: interface.to_string(),
            transport: Transport::RawSocket,
            watchdog: Some(SM_WATCHDOG),
            pdu_timeout: Duration::from_millis(50),
            pdu_retries: 2,
            setups: vec![setup],
        })
        .err()
        .expect("the download is refused");
        let text = e.to_string();
        eprintln!("refused: {text}");
        assert!(
            matches!(e, SessionError::Configure { position: 0, .. }),
            "{e:?}"
        );
        assert!(text.contains("0x6076"), "{text}");
    });
}

#[test]
fn the_akd_image_reaches_op_through_ethercrab() {
    if let Err(e) = require_root() {
        eprintln!("SKIPPED (not root): AKD over veth: {e}");
        return;
    }
    let dump =
        std::fs::read(flexaxis_esc::reference::eeproms().join("akd.hex")).expect("the AKD image");
    let image = SiiImage::from_dump(&dump).unwrap();
    let description = image.parse().unwrap();
    let mailbox = description.identity.standard_mailbox.receive_size;
    let dictionary = ObjectDictionary::from_description(&description, 0x0002_0192);
    let (device, _coe) = subdevice_with_coe("AKD", &image, dictionary, mailbox).unwrap();
    let chain = Mutex::new(Chain::new(vec![device]));
    on_the_wire(&chain, |interface| {
        let session = Session::open(SessionConfig {
            interface: interface.to_string(),
            transport: Transport::RawSocket,
            watchdog: Some(SM_WATCHDOG),
            pdu_timeout: Duration::from_millis(50),
            pdu_retries: 2,
            setups: Vec::new(),
        })
        .expect("the AKD reaches OP");
        let found = &session.subdevices()[0];
        eprintln!("AKD as ethercrab found it: {found:?}");
        assert_eq!(found.name, "AKD");
        assert_eq!(
            (found.outputs, found.inputs),
            (6, 6),
            "0x1701 and 0x1B01, 48 bits each"
        );
        assert_eq!(chain.lock().unwrap().devices()[0].al_state(), AlState::Op);
        session.exchange().expect("a cycle in OP");
        session.close().expect("back to INIT");
        assert_eq!(chain.lock().unwrap().devices()[0].al_state(), AlState::Init);
    });
}

#[test]
fn a_pulled_cable_times_the_master_out_and_the_drive_watchdog_stops_x() {
    if let Err(e) = require_root() {
        eprintln!("SKIPPED (not root): cable pulled over veth: {e}");
        return;
    }
    let run = robot_run("placeholder");
    let bus = Mutex::new(VirtualBus::from_run(&run, monotonic_ns()).unwrap());
    let lock = || bus.lock().unwrap();
    on_the_wire(&bus, |interface| {
        let session = open_robot_bus(interface, Transport::RawSocket);
        let mut master = CyclicMaster::new(&session);
        master.enable_all();
        for _ in 0..100 {
            master.cycle(200);
        }
        assert_eq!(master.exchange_errors, 0);
        let v = lock().truth(X).unwrap().v1;
        assert!(v > 0.1, "X moving at {v} m/s");
        lock().pull_cable(monotonic_ns(), 400_000_000);
        let pulled = Instant::now();
        while pulled.elapsed() < Duration::from_millis(400) {
            master.cycle(200);
        }
        assert!(
            master.exchange_errors > 0,
            "the master timed out while the cable was out"
        );
        let guard = lock();
        let drive = guard.servo(X).unwrap();
        assert_eq!(
            drive.state(),
            State::Fault,
            "statusword {:#06x}",
            drive.statusword()
        );
        assert_eq!(drive.error_code(), SM_WATCHDOG_ERROR_CODE);
        let counters = guard.fault_counters();
        assert_eq!(counters.cable_pulls, 1);
        assert!(counters.frames_dropped_cable_pulled > 0);
        eprintln!(
            "cable pulled 400 ms: {} exchanges timed out, {} frames swallowed, X in Fault",
            master.exchange_errors, counters.frames_dropped_cable_pulled
        );
        drop(guard);
        // Plugged back in: the bus answers again (the drives stay in SAFE-OP + error until
        // the master acknowledges, which this test leaves out).
        let errors = master.exchange_errors;
        for _ in 0..20 {
            master.cycle(0);
        }
        assert_eq!(master.exchange_errors, errors, "the bus answers again");
    });
}
