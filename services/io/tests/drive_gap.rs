//! The simulated drive is a device of its own: when the I/O process wakes late (a host stall,
//! a freeze), the drive's cycles it slept through run first, at their own instants, without the
//! commands that waited in the process's buffer. Its watchdog trips when it is due, its quick
//! stop brakes from there, and the axis ends where a real drive would have stopped it.

mod common;

use common::{Commands, Frames};
use flexaxis_io::drive_logic::{DriveLogic, DriveLogicParams, Transition};
use flexaxis_io::io_loop::{simulated_backend, IoEvent, IoEventKind, IoLoop, Tick, Timing};
use flexaxis_io::DriveBackend;
use flexaxis_rt::EventQueue;
use ipc_types::messages::{DriveCommand, LawCode, Limits, SensorFrame};
use ipc_types::Config;
use std::sync::Arc;

/// Axis 0's frame of the last machine frame published.
fn last(frames: &Frames) -> &SensorFrame {
    &frames.0.last().unwrap().axes[0]
}

const EPOCH: u64 = 1_000_000_000;

#[test]
fn a_stalled_io_process_leaves_the_drive_to_trip_and_stop_on_time() {
    let cfg = Config::default();
    let timing = Timing::from_config(&cfg, EPOCH);
    let events = Arc::new(EventQueue::<IoEvent>::new(1024));
    let mut io = IoLoop::single(
        simulated_backend(&cfg, 0.0),
        DriveLogic::new(DriveLogicParams::from_config(&cfg)),
        Limits::from_plant(&cfg.plant.params()),
        timing,
        None,
        Some(events.clone()),
    );
    let (mut commands, mut frames) = (Commands::default(), Frames::default());
    let mass = cfg.plant.m1 + cfg.plant.m2;
    let force = 1000.0;
    // 300 ms of a controller commanding 1 kN every sample, 300 us after it, from each frame.
    let mut seq = 0;
    let mut last_applied = 0;
    for j in 0..1200u64 {
        if j % timing.ratio == 2 {
            if let Some(f) = frames.0.last().map(|m| m.axes[0]) {
                seq += 1;
                let t = f.t_ns + 300_000;
                commands.push_one(DriveCommand::new(
                    seq,
                    t,
                    force,
                    true,
                    LawCode::Industrial,
                    f.seq,
                    f.t_ns,
                ));
                last_applied = timing.at(j);
            }
        }
        io.sub_tick(
            Tick {
                index: j,
                missed: 0,
                woke_ns: timing.at(j),
            },
            &mut commands,
            &mut frames,
        );
    }
    let before = io.backend().truth(0).unwrap();
    let frames_before = frames.0.len();
    // A command that came meanwhile waits in the buffer: a stalled master never delivers it.
    seq += 1;
    commands.push_one(DriveCommand::new(
        seq,
        timing.at(1201),
        force,
        true,
        LawCode::Industrial,
        last(&frames).seq,
        last(&frames).t_ns,
    ));
    // The process stalls for 600 ms and wakes once (it thought it had missed nothing).
    let woke = timing.at(1200) + 600_000_000;
    io.sub_tick(
        Tick {
            index: 1200,
            missed: 0,
            woke_ns: woke,
        },
        &mut commands,
        &mut frames,
    );
    let mut trip = None;
    let mut torque_off = None;
    events.drain(|e| match e.kind {
        IoEventKind::Drive(Transition::WatchdogTripped) => trip = Some(e.t_ns),
        IoEventKind::Drive(Transition::TorqueOff) => torque_off = Some(e.t_ns),
        _ => {}
    });
    let watchdog = (cfg.runtime.watchdog_ms * 1e6) as u64;
    let trip = trip.expect("the watchdog tripped during the stall");
    // At the drive's first cycle at or after its last command + the watchdog.
    assert!(
        trip >= last_applied + watchdog && trip < last_applied + watchdog + timing.sub_period_ns,
        "tripped at {} ns after the last command",
        trip - last_applied
    );
    let torque_off = torque_off.expect("the quick stop ended in torque off during the stall");
    assert!(torque_off < woke);
    // The axis where the drive's own stop left it: the held force for the watchdog time from
    // the speed at the last command, then the quick stop, d = v0 T + a T^2 / 2 + v^2 / (2 a_q).
    let after = io.backend().truth(0).unwrap();
    let t_hold = (trip - timing.at(1199)) as f64 * 1e-9;
    let a = force / mass;
    let v_trip = before.v1 + a * t_hold;
    let expected = before.v1 * t_hold
        + 0.5 * a * t_hold * t_hold
        + v_trip * v_trip / (2.0 * cfg.runtime.quick_stop_decel);
    let travel = after.x1 - before.x1;
    assert!(
        (travel - expected).abs() < 0.05 * expected,
        "travel {travel} m, expected {expected} m"
    );
    // The motor braked to rest; the load still rings on its spring (the quick stop's
    // deceleration a_q excites it with an amplitude of about a_q / w^2 = 4 mm).
    assert!(after.v1.abs() < 5e-3, "motor at rest: {after:?}");
    assert!(
        (after.x2 - after.x1).abs() < 5e-3,
        "load ringing: {after:?}"
    );
    // Only the latest sample instant of the gap is published, and it reports the age of the
    // command the drive held while it applied it: up to the trip (braking on its own, the drive
    // no longer applies it).
    assert_eq!(frames.0.len(), frames_before + 1);
    let f = last(&frames);
    assert_eq!(f.t_ns, timing.at(timing.index_at_or_before(woke) / 4 * 4));
    assert!(
        f.held_cmd_age_ns >= watchdog && f.held_cmd_age_ns < watchdog + 5_000_000,
        "held {} ns, watchdog {watchdog} ns",
        f.held_cmd_age_ns
    );
    // 601 sample instants in the 600 ms, one published.
    assert_eq!(io.counters().frames_missed, 600);
    // The command that waited is taken only now, by a latched drive: ignored.
    assert_eq!(io.drive(0).counters().ignored, 1);
}
