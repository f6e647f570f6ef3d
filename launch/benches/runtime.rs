//! Runtime benchmarks (not tests): one-way latency of the project's sensor channel against a bare
//! iceoryx2 publisher/subscriber and a Unix domain socket, and the controller's cycle cost against
//! the cost of the law alone. Prints markdown tables; run with
//! `cargo bench -p flexaxis --bench runtime`.
//!
//! Method for the channels: two threads pinned to CPUs 0 and 1; the sender stamps
//! CLOCK_MONOTONIC into a one-axis `MachineFrame` (the sensor service's sample: 16 slots of
//! 112-byte `SensorFrame`s, 1816 bytes), the receiver busy-polls and records
//! `now - stamp`, then answers on the reverse channel; the sender waits for the answer before the
//! next message, so nothing queues. The same busy-polling is used for all three transports.

use flexaxis_controller::axis::{AxisConfig, AxisController, CycleTiming};
use flexaxis_controller::budget::BudgetLimits;
use flexaxis_controller::laws::{Law, Measurement, Reference};
use flexaxis_controller::machine::{MachineAxis, MachineController, StopSettings};
use flexaxis_rt::latency::new_histogram;
use flexaxis_rt::monotonic_ns;
use hdrhistogram::Histogram;
use ipc_types::messages::{
    ControlRequest, ControlRequestKind, DriveCommand, LawCode, Limits, MachineCommand,
    MachineFrame, MachineSample, SensorFrame,
};
use ipc_types::services::{self, NamespaceGuard};
use ipc_types::{Config, ControllerParams, LawKind, PlantParams};
use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::sync::{Arc, Barrier};

const MESSAGES: usize = 100_000;
const WARMUP: usize = 5_000;

fn frame(seq: u64) -> SensorFrame {
    let mut f = SensorFrame {
        seq,
        t_ns: monotonic_ns(),
        x1: 0.25,
        a2: -1.0,
        ..Default::default()
    };
    f.set_flags(false, false, false);
    f
}

/// `f` as the one axis of a machine sample.
fn sample(f: SensorFrame) -> MachineFrame {
    let mut m = MachineFrame::empty(f.seq, f.t_ns);
    m.axes[0] = f;
    m.axis_count = 1;
    m
}

fn command(c: DriveCommand) -> MachineCommand {
    let mut m = MachineCommand::empty(c.seq, c.t_ns);
    m.axes[0] = c;
    m.axis_count = 1;
    m
}

fn pin(cpu: usize) {
    let _ = flexaxis_rt::sched::pin_to_cpu(cpu);
}

fn row(name: &str, h: &Histogram<u64>) -> String {
    let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
    format!(
        "| {name} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} |",
        h.len(),
        us(0.5),
        us(0.99),
        us(0.999),
        us(0.9999),
        h.max() as f64 / 1e3
    )
}

/// The ping (sensor frames) and pong (drive commands) services: the project's own settings
/// functions, or plain iceoryx2 builder calls with the same buffer settings.
fn open_ping_pong(
    node: &services::IpcNode,
    project: bool,
) -> (
    services::Service<MachineFrame>,
    services::Service<MachineCommand>,
) {
    if project {
        return (
            services::sensor_service(node).unwrap(),
            services::drive_command_service(node).unwrap(),
        );
    }
    let ping = node
        .service_builder(&"bare/ping".try_into().unwrap())
        .publish_subscribe::<MachineFrame>()
        .history_size(0)
        .subscriber_max_buffer_size(2)
        .enable_safe_overflow(true)
        .open_or_create()
        .unwrap();
    let pong = node
        .service_builder(&"bare/pong".try_into().unwrap())
        .publish_subscribe::<MachineCommand>()
        .history_size(0)
        .subscriber_max_buffer_size(2)
        .enable_safe_overflow(true)
        .open_or_create()
        .unwrap();
    (ping, pong)
}

/// Ping-pong over iceoryx2; `project` uses the project's service settings (sensor frames out,
/// drive commands back, through `ipc_types::services` and the receiver's validation), otherwise
/// plain iceoryx2 builder calls with the same buffer settings and no validation.
fn iceoryx2_one_way(project: bool) -> Histogram<u64> {
    let ns = NamespaceGuard::new(if project {
        "bench_project"
    } else {
        "bench_bare"
    })
    .unwrap();
    let cfg = ns.config().clone();
    let node = services::create_node(&cfg, "tx").unwrap();
    let (ping, pong) = open_ping_pong(&node, project);
    let publ = services::publisher(&ping).unwrap();
    let sub = pong.subscriber_builder().create().unwrap();
    let barrier = Arc::new(Barrier::new(2));
    let (cfg2, b2) = (cfg.clone(), barrier.clone());
    let receiver = std::thread::spawn(move || {
        pin(1);
        let node = services::create_node(&cfg2, "rx").unwrap();
        let (ping, pong) = open_ping_pong(&node, project);
        let sub = ping.subscriber_builder().create().unwrap();
        let publ = pong.publisher_builder().create().unwrap();
        b2.wait();
        let mut h = new_histogram();
        let mut last_seq = 0;
        let limits = [Limits::default()];
        for i in 0..MESSAGES + WARMUP {
            let f = loop {
                if let Some(s) = sub.receive().unwrap() {
                    break *s.payload();
                }
                std::hint::spin_loop();
            };
            if project {
                f.validate(last_seq, &limits).expect("valid frame");
                last_seq = f.seq;
            }
            let now = monotonic_ns();
            if i >= WARMUP {
                let _ = h.record((now - f.t_ns).max(1));
            }
            let cmd = command(DriveCommand::new(
                f.seq,
                now,
                0.0,
                false,
                LawCode::Accfb,
                f.seq,
                f.t_ns,
            ));
            publ.loan_uninit()
                .unwrap()
                .write_payload(cmd)
                .send()
                .unwrap();
        }
        h
    });
    pin(0);
    barrier.wait();
    // Both sides exist: iceoryx2 connects lazily, so give the connection a first message.
    std::thread::sleep(std::time::Duration::from_millis(50));
    for i in 0..MESSAGES + WARMUP {
        publ.loan_uninit()
            .unwrap()
            .write_payload(sample(frame(i as u64 + 1)))
            .send()
            .unwrap();
        loop {
            if sub.receive().unwrap().is_some() {
                break;
            }
            std::hint::spin_loop();
        }
    }
    let h = receiver.join().unwrap();
    drop((publ, sub, node));
    h
}

fn uds_one_way() -> Histogram<u64> {
    let (mut a, mut b) = UnixStream::pair().unwrap();
    a.set_nonblocking(true).unwrap();
    b.set_nonblocking(true).unwrap();
    let size = std::mem::size_of::<MachineFrame>();
    let receiver = std::thread::spawn(move || {
        pin(1);
        let mut h = new_histogram();
        let mut buf = vec![0u8; size];
        for i in 0..MESSAGES + WARMUP {
            let mut got = 0;
            while got < size {
                match b.read(&mut buf[got..]) {
                    Ok(n) => got += n,
                    Err(_) => std::hint::spin_loop(),
                }
            }
            let now = monotonic_ns();
            let t = u64::from_ne_bytes(buf[8..16].try_into().unwrap());
            if i >= WARMUP {
                let _ = h.record((now - t).max(1));
            }
            while b.write(&buf[..48]).is_err() {}
        }
        h
    });
    pin(0);
    let mut back = [0u8; 48];
    for i in 0..MESSAGES + WARMUP {
        let f = sample(frame(i as u64 + 1));
        // SAFETY: MachineFrame is repr(C), Copy and has no padding (pinned by the layout tests).
        let bytes =
            unsafe { std::slice::from_raw_parts(&f as *const MachineFrame as *const u8, size) };
        let mut sent = 0;
        while sent < size {
            if let Ok(n) = a.write(&bytes[sent..]) {
                sent += n;
            }
        }
        let mut got = 0;
        while got < 48 {
            if let Ok(n) = a.read(&mut back[got..]) {
                got += n;
            }
        }
    }
    receiver.join().unwrap()
}

fn axis_config() -> AxisConfig {
    let cfg = Config::default();
    AxisConfig {
        controller: cfg.controller.params(),
        sensors: cfg.sensors.params(),
        limits: Limits::from_plant(&PlantParams::default()),
        budget: BudgetLimits::from_margins(Some(3.6e-3), Some(13.7e-3), 2.0),
        stop_decel: 4.0,
        sensor_stale_ns: 2_000_000,
        max_stale_cycles: 5,
        plan_capacity: 20_000,
    }
}

/// The process's loop of one axis, enabled and holding.
fn one_axis_machine() -> MachineController {
    let mut m = MachineController::new(
        &[MachineAxis {
            config: axis_config(),
            flexible: true,
            a_max: f64::INFINITY,
        }],
        StopSettings {
            path_decel: 4.0,
            quick_stop_decel: 10.0,
        },
    );
    let t0 = 1_000_000_000;
    m.begin_cycle(t0);
    let mut f = frame(1);
    f.t_ns = t0;
    f.drive_status = ipc_types::messages::DriveStatus::ENABLED;
    m.on_frame(&sample(f));
    m.on_request(&ControlRequest::new(1, t0, 1, ControlRequestKind::Enable));
    m.cycle(&CycleTiming {
        now_ns: t0,
        ..Default::default()
    });
    m
}

fn axis() -> AxisController {
    let mut a = AxisController::new(axis_config());
    let t0 = 1_000_000_000;
    a.begin_cycle(t0);
    let mut f = frame(1);
    f.t_ns = t0;
    f.drive_status = ipc_types::messages::DriveStatus::ENABLED;
    a.on_frame(&f);
    a.on_request(&ControlRequest::new(1, t0, 1, ControlRequestKind::Enable));
    a.cycle(&CycleTiming {
        now_ns: t0,
        ..Default::default()
    });
    a
}

fn cycle_costs() -> Vec<(String, Histogram<u64>)> {
    let n = 200_000u64;
    let mut out = Vec::new();

    let p = ControllerParams::default();
    let mut law = Law::new(LawKind::Accfb, &p);
    let mut h = new_histogram();
    let r = Reference {
        x1: 0.3,
        v1: 1.0,
        a1: 2.0,
    };
    for i in 0..n {
        let m = Measurement {
            x1: 0.3 + i as f64 * 1e-9,
            v1: 0.99,
            a2: 1.5,
        };
        let t = monotonic_ns();
        let u = law.step(&r, &m);
        let dt = monotonic_ns() - t;
        std::hint::black_box(u);
        let _ = h.record(dt.max(1));
    }
    out.push(("law alone (accfb step)".into(), h));

    let mut a = axis();
    let mut h = new_histogram();
    for k in 2..n {
        let t_ns = 1_000_000_000 + k * 1_000_000;
        let mut f = frame(k);
        f.t_ns = t_ns;
        f.drive_status = ipc_types::messages::DriveStatus::ENABLED;
        let t = monotonic_ns();
        a.begin_cycle(t_ns + 300_000);
        a.on_frame(&f);
        let o = a.cycle(&CycleTiming {
            sample_ns: t_ns,
            scheduled_ns: t_ns + 300_000,
            woke_ns: t_ns + 300_000,
            now_ns: t_ns + 300_010,
            ..Default::default()
        });
        std::hint::black_box(o.command);
        let _ = h.record((monotonic_ns() - t).max(1));
    }
    out.push((
        "controller cycle logic (validate frame, budget, state machine, law)".into(),
        h,
    ));

    // The process's whole cycle: receive over iceoryx2, run, publish command and telemetry.
    let ns = NamespaceGuard::new("bench_cycle").unwrap();
    let node = services::create_node(ns.config(), "bench").unwrap();
    let sensor_pub = services::publisher(&services::sensor_service(&node).unwrap()).unwrap();
    let sensor_sub = services::subscriber(&services::sensor_service(&node).unwrap()).unwrap();
    let cmd_pub = services::publisher(&services::drive_command_service(&node).unwrap()).unwrap();
    let cmd_sub = services::subscriber(&services::drive_command_service(&node).unwrap()).unwrap();
    let tel_pub = services::publisher(&services::telemetry_service(&node).unwrap()).unwrap();
    let tel_sub = services::subscriber(&services::telemetry_service(&node).unwrap()).unwrap();
    let mut m = one_axis_machine();
    let mut h = new_histogram();
    for k in 2..n {
        let t_ns = 1_000_000_000 + k * 1_000_000;
        let mut f = frame(k);
        f.t_ns = t_ns;
        f.drive_status = ipc_types::messages::DriveStatus::ENABLED;
        sensor_pub
            .loan_uninit()
            .unwrap()
            .write_payload(sample(f))
            .send()
            .unwrap();
        let t = monotonic_ns();
        m.begin_cycle(t_ns + 300_000);
        while let Some(s) = sensor_sub.receive().unwrap() {
            m.on_frame(s.payload());
        }
        let o = m.cycle(&CycleTiming {
            sample_ns: t_ns,
            scheduled_ns: t_ns + 300_000,
            woke_ns: t_ns + 300_000,
            now_ns: t_ns + 300_010,
            ..Default::default()
        });
        if let Some(c) = o.command {
            cmd_pub
                .loan_uninit()
                .unwrap()
                .write_payload(*c)
                .send()
                .unwrap();
        }
        for telemetry in o.telemetry {
            tel_pub
                .loan_uninit()
                .unwrap()
                .write_payload(*telemetry)
                .send()
                .unwrap();
        }
        let _ = h.record((monotonic_ns() - t).max(1));
        while cmd_sub.receive().unwrap().is_some() {}
        while tel_sub.receive().unwrap().is_some() {}
    }
    out.push((
        "whole controller cycle with iceoryx2 receive + 2 publishes".into(),
        h,
    ));
    out
}

/// One transport per process: iceoryx2 0.10 does not come back to a clean state for a second
/// ping-pong in the same process (the second run never connects), so each case runs in a child.
fn case(name: &str) -> Histogram<u64> {
    match name {
        "project" => iceoryx2_one_way(true),
        "bare" => iceoryx2_one_way(false),
        "uds" => uds_one_way(),
        _ => panic!("unknown case {name}"),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.iter().any(|a| a == "--list") {
        return;
    }
    if let Some(i) = args.iter().position(|a| a == "--case") {
        let h = case(&args[i + 1]);
        let label = match args[i + 1].as_str() {
            "project" => "project sensor channel (iceoryx2, flexaxis settings and validation)",
            "bare" => "bare iceoryx2 publisher/subscriber (same buffer settings, no validation)",
            _ => "Unix domain socket (stream pair)",
        };
        println!("{}", row(label, &h));
        return;
    }
    println!(
        "## One-way latency, {MESSAGES} messages of {} bytes, ping-pong, busy-polling receiver\n",
        std::mem::size_of::<SensorFrame>()
    );
    println!("| transport | samples | p50 [us] | p99 [us] | p99.9 [us] | p99.99 [us] | max [us] |");
    println!("|---|---|---|---|---|---|---|");
    let exe = std::env::current_exe().unwrap();
    for c in ["project", "bare", "uds"] {
        let out = std::process::Command::new(&exe)
            .args(["--case", c])
            .output()
            .unwrap();
        print!("{}", String::from_utf8_lossy(&out.stdout));
        if !out.status.success() {
            println!(
                "| {c} | failed: {} |",
                String::from_utf8_lossy(&out.stderr).trim()
            );
        }
    }
    println!("\n## Controller cost per cycle\n");
    println!("| what | samples | p50 [us] | p99 [us] | p99.9 [us] | p99.99 [us] | max [us] |");
    println!("|---|---|---|---|---|---|---|");
    for (name, h) in cycle_costs() {
        println!("{}", row(&name, &h));
    }
}
