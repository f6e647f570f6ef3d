//! The I/O loop body does not allocate: 120 000 sub-ticks (30 s of 4 kHz drive cycles) of
//! [`IoLoop::sub_tick`] against real iceoryx2 ports in a private namespace, for the one-axis
//! machine of the default configuration and for the three axes of `launch/robot.toml`, with this test
//! acting as the controller on the same thread (reading frames, sending commands, going silent
//! to trip the watchdog, acknowledging, sending a bad command now and then), and the loop waking
//! 3 ms late now and then (the drive's cycles of the gap). Times are
//! synthetic, nothing sleeps. Allocations are counted per thread, and only inside the body.
//!
//! One exception is pinned rather than hidden: iceoryx2 0.10's `Publisher::loan_uninit` heap-
//! allocates one small reference-counted state per loaned sample (`SampleMutUninit::new` ->
//! `ChunkMutSharedState::new` -> `ArcThreadSafetyPolicy::new`, freed again by `send`), and no
//! public API avoids it. The test counts the allocations inside `FrameSink::publish` apart and
//! asserts exactly one per frame, and zero everywhere else in the body.

mod common;

use flexaxis_io::io_loop::{
    machine_limits, simulated_machine_backend, FrameSink, IoLoop, PortError, Tick, Timing,
};
use flexaxis_io::DriveBackend;
use flexaxis_rt::alloc_count::{allocations_on_this_thread, CountingAllocator};
use flexaxis_rt::process::LatencySample;
use flexaxis_rt::EventQueue;
use ipc_types::config::RuntimeSection;
use ipc_types::machine::{MachineParams, MAX_AXES};
use ipc_types::machine_config::MachineConfig;
use ipc_types::messages::{
    DriveCommand, DriveStatus, LawCode, MachineFrame, MachineSample, RejectKind, SeqGate,
};
use ipc_types::services::{self, NamespaceGuard, Pub};
use ipc_types::Config;
use std::sync::Arc;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn allocations() -> u64 {
    allocations_on_this_thread()
}

/// The real publisher, with the allocations made inside `publish` counted apart.
struct SeparatelyCounted<'a> {
    inner: &'a mut Pub<MachineFrame>,
    allocations: u64,
}

impl FrameSink for SeparatelyCounted<'_> {
    fn publish(&mut self, frame: &MachineFrame) -> Result<(), PortError> {
        let before = allocations();
        let r = self.inner.publish(frame);
        self.allocations += allocations() - before;
        r
    }
}

const SUB_TICKS: u64 = 120_000;
const WARM_UP: u64 = 2_000;
/// Every this many sub-ticks the controller goes silent for SILENCE sub-ticks (25 ms, five
/// times the 5 ms watchdog).
const PHASE: u64 = 20_000;
const SILENCE: u64 = 100;

#[test]
fn io_loop_body_does_not_allocate_in_steady_state() {
    let probe = allocations();
    drop(std::hint::black_box(vec![1u8; 16]));
    assert!(allocations() > probe, "the counter must see an allocation");

    let single = MachineConfig::from_single(&Config::default());
    run(&single.machine, &single.runtime, "io_noalloc");
    let robot = common::robot();
    assert_eq!(robot.machine.axes.len(), 3);
    run(&robot.machine, &robot.runtime, "io_noalloc3");
}

fn run(machine: &MachineParams, runtime: &RuntimeSection, namespace: &str) {
    let n = machine.axes.len();
    let ns = NamespaceGuard::new(namespace).unwrap();
    let limits = machine_limits(machine);
    {
        let io_node = services::create_node(ns.config(), "io").unwrap();
        let ctl_node = services::create_node(ns.config(), "controller").unwrap();
        let mut frames_out =
            services::publisher(&services::sensor_service(&io_node).unwrap()).unwrap();
        let mut commands_in =
            services::subscriber(&services::drive_command_service(&io_node).unwrap()).unwrap();
        let frames_in =
            services::subscriber(&services::sensor_service(&ctl_node).unwrap()).unwrap();
        let commands_out =
            services::publisher(&services::drive_command_service(&ctl_node).unwrap()).unwrap();

        let timing = Timing::for_machine(machine, runtime, 5_000_000_000);
        assert_eq!((timing.sub_period_ns, timing.ratio), (250_000, 4));
        let latency = Arc::new(EventQueue::<LatencySample>::new(1024));
        let events = Arc::new(EventQueue::new(1024));
        let mut io = IoLoop::for_machine(
            simulated_machine_backend(machine, 0.0).unwrap(),
            machine,
            runtime,
            &limits,
            timing,
            Some(latency.clone()),
            Some(events.clone()),
        )
        .unwrap();

        let mut frame_gate = SeqGate::new();
        let mut last_frame: Option<MachineFrame> = None;
        // The controller's previous position per axis, for a velocity where the encoder gives
        // none (realistic sensors).
        let mut x_prev = [f64::NAN; MAX_AXES];
        let mut cmd_seq = 0u64;
        let mut commands_sent = 0u64;
        let mut nan_sent = 0u64;
        let mut acks_sent = 0u64;
        let mut enabled_frames = 0u64;
        let mut counted = 0u64;
        let mut in_publish = 0u64;
        let mut frames_counted = 0u64;
        let x_ref: Vec<f64> = machine.path.start.iter().map(|x| x + 0.01).collect();
        let ts = timing.sample_period_ns() as f64 * 1e-9;
        // Within each axis's force limit (a command beyond it is refused).
        let f_max: Vec<f64> = machine
            .axes
            .iter()
            .map(|a| a.plant.force_limit().min(5e3 / 0.9) * 0.9)
            .collect();

        for j in 0..SUB_TICKS {
            // Now and then a wake-up 3 ms late (a host stall): the drives run the cycles of
            // the gap by themselves, and the sub-ticks after it find their grid points done.
            let woke = if j % 5_000 == 4_321 {
                timing.at(j) + 3_000_000
            } else {
                timing.at(j) + (j * 7919) % 40_000
            };
            // The controller, one sub-tick after each sample instant.
            if j % timing.ratio == 1 {
                while let Some(s) = frames_in.receive().unwrap() {
                    let f: MachineFrame = *s;
                    frame_gate
                        .check_sample(&f, &limits)
                        .expect("frames are valid");
                    last_frame = Some(f);
                }
                let silent = j % PHASE >= PHASE / 2 && j % PHASE < PHASE / 2 + SILENCE;
                if let (Some(m), false) = (last_frame, silent) {
                    cmd_seq += 1;
                    // Every 997th container carries a NaN force, in one axis's slot.
                    let bad = cmd_seq % 997 == 996;
                    let bad_axis = (cmd_seq / 997) as usize % n;
                    let mut cmd =
                        ipc_types::messages::MachineCommand::empty(cmd_seq, woke - 10_000);
                    cmd.axis_count = n as u32;
                    for (i, f) in m.used().iter().enumerate() {
                        let status = f.drive_status();
                        let latched = status.contains(DriveStatus::WATCHDOG_TRIPPED);
                        if i == 0 {
                            enabled_frames += u64::from(status.contains(DriveStatus::ENABLED));
                            acks_sent += u64::from(latched);
                        }
                        // The controller's protocol: enable=0 in its Fault state, then enable=1.
                        let enable = !latched;
                        let v1 = if f.v1_valid() {
                            f.v1
                        } else if x_prev[i].is_finite() {
                            (f.x1 - x_prev[i]) / ts
                        } else {
                            0.0
                        };
                        x_prev[i] = f.x1;
                        let force = 5.4e5 * (x_ref[i] - f.x1) - 1.1e4 * v1;
                        let f_max = f_max[i];
                        let force = force.clamp(-f_max, f_max);
                        cmd.axes[i] = DriveCommand::new(
                            cmd_seq,
                            woke - 10_000,
                            if bad && i == bad_axis {
                                f64::NAN
                            } else {
                                force
                            },
                            enable,
                            LawCode::Accfb,
                            f.seq,
                            f.t_ns,
                        );
                    }
                    commands_out.send_copy(cmd).unwrap();
                    commands_sent += 1;
                    nan_sent += u64::from(bad);
                }
            }
            let mut sink = SeparatelyCounted {
                inner: &mut frames_out,
                allocations: 0,
            };
            let frames_before = io.counters().frames_published;
            let before = allocations();
            io.sub_tick(
                Tick {
                    index: j,
                    missed: 0,
                    woke_ns: woke,
                },
                &mut commands_in,
                &mut sink,
            );
            let after = allocations();
            if j >= WARM_UP {
                counted += after - before - sink.allocations;
                in_publish += sink.allocations;
                frames_counted += io.counters().frames_published - frames_before;
            }
            // Stand-ins for the recorder and logger threads.
            latency.drain(|_| {});
            events.drain(|_| {});
        }

        assert_eq!(
            counted,
            0,
            "{n} axes: allocations in {} sub-ticks",
            SUB_TICKS - WARM_UP
        );
        assert_eq!(
            in_publish, frames_counted,
            "iceoryx2 0.10 allocates exactly one shared state per loan; if this fails with 0, \
             an iceoryx2 upgrade removed it: tighten the test to zero"
        );

        // The loop did the work, not nothing.
        let c = io.counters();
        assert_eq!(c.sub_ticks, SUB_TICKS);
        // Every sample instant is published but those a late wake-up passed (counted).
        assert!(c.frames_missed > 0);
        assert_eq!(
            c.frames_published + c.frames_missed,
            SUB_TICKS / timing.ratio
        );
        assert_eq!(io.frame_seq(), c.frames_published);
        assert!(frame_gate.accepted > SUB_TICKS / timing.ratio / 2);
        assert_eq!(c.commands_received, commands_sent);
        // A container with one bad slot is rejected whole, once, and counted on its axis.
        assert_eq!(io.gate().rejects.get(RejectKind::NonFinite), nan_sent);
        assert_eq!(
            io.gate().accepted + io.gate().rejects.total(),
            commands_sent
        );
        assert!(
            (0..n).all(|i| io.rejects_of_axis(i) > 0),
            "a bad slot on every axis"
        );
        assert!(nan_sent > 0);
        let silences = SUB_TICKS / PHASE;
        for (i, d) in io.drives().iter().enumerate() {
            let d = d.counters();
            assert_eq!(d.watchdog_trips, silences, "axis {i}: one trip per silence");
            assert_eq!(d.latch_clears, silences, "axis {i}: each acknowledged");
            // Held near x_ref between the silences.
            let x1 = io.backend().truth(i).unwrap().x1;
            assert!((x1 - x_ref[i]).abs() < 1e-3, "axis {i}: x1 = {x1}");
        }
        assert!(acks_sent >= silences);
        assert!(enabled_frames > SUB_TICKS / timing.ratio / 2);
    }
    assert_eq!(
        services::remove_namespace(ns.config(), ns.namespace(), ns.root()),
        Vec::<std::path::PathBuf>::new()
    );
}
