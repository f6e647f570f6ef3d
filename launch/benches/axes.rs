//! Scaling benchmark (not a test): what one 1 kHz loop costs for 1, 3, 8, 16 and 64 axes, on
//! this machine, in one run. Prints markdown tables; run with
//! `cargo bench -p flexaxis --bench axes`.
//!
//! - Controller cycle logic: the `MachineController` the controller process runs, without IPC:
//!   one `MachineFrame` of N fresh frames validated and taken, every axis's cycle (budget, state
//!   machine, law), the machine's stop check and its `MachineCommand`, every axis holding under
//!   acceleration feedback with an enabled drive. A machine holds at most 16 axes; 64 axes are
//!   four machines of 16 in the same loop.
//! - I/O loop physics: the coupled `Machine` advanced over one controller period as the I/O
//!   process does at its 4 kHz drive rate (4 x 250 us, RK4), plus every axis's sensors sampled
//!   once. A machine holds at most 16 axes (`MAX_AXES`); 64 axes are four machines of 16.
//! - Message layout for 16 axes: one service of `MachineFrame` (16 frames per sample), against 16
//!   services of one frame; publish and receive in one thread (the cost each cycle pays, not
//!   the latency between processes).
//!
//! Each figure is the distribution of one whole cycle's duration (CLOCK_MONOTONIC around it),
//! after a warm-up, with the process pinned to CPU 1 when allowed.

use flexaxis_controller::axis::{AxisConfig, CycleTiming};
use flexaxis_controller::budget::BudgetLimits;
use flexaxis_controller::machine::{MachineAxis, MachineController, StopSettings};
use flexaxis_io::machine::Machine;
use flexaxis_io::sensors::Sensors;
use flexaxis_rt::latency::new_histogram;
use flexaxis_rt::monotonic_ns;
use hdrhistogram::Histogram;
use ipc_types::machine::{AxisPlant, StiffnessLaw, MAX_AXES};
use ipc_types::messages::AxisState;
use ipc_types::messages::{
    ControlRequest, ControlRequestKind, DriveStatus, Limits, MachineFrame, SensorFrame,
};
use ipc_types::services::{self, NamespaceGuard, ServiceSpec};
use ipc_types::{Config, PlantParams, SensorParams};

const CYCLES: u64 = 20_000;
const WARMUP: u64 = 2_000;
const COUNTS: [usize; 5] = [1, 3, 8, 16, 64];

fn row(name: &str, n: usize, h: &Histogram<u64>) -> String {
    let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
    format!(
        "| {name} | {n} | {:.2} | {:.2} | {:.2} | {:.2} | {:.3} |",
        us(0.5),
        us(0.99),
        us(0.999),
        h.max() as f64 / 1e3,
        us(0.5) / n as f64
    )
}

fn frame(seq: u64, t_ns: u64) -> SensorFrame {
    let mut f = SensorFrame {
        seq,
        t_ns,
        x1: 0.25 + seq as f64 * 1e-9,
        a2: -1.0,
        drive_status: DriveStatus::ENABLED,
        ..Default::default()
    };
    f.set_flags(true, false, false);
    f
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

/// The sample of `n` axes' frames of sample `seq`.
fn sample(n: usize, seq: u64, t_ns: u64) -> MachineFrame {
    let mut m = MachineFrame::empty(seq, t_ns);
    for slot in &mut m.axes[..n] {
        *slot = frame(seq, t_ns);
    }
    m.axis_count = n as u32;
    m
}

/// A machine of `n` <= 16 axes, enabled and holding.
fn holding_machine(n: usize, t0: u64) -> MachineController {
    let axes = vec![
        MachineAxis {
            config: axis_config(),
            flexible: true,
            a_max: f64::INFINITY,
        };
        n
    ];
    let mut m = MachineController::new(
        &axes,
        StopSettings {
            path_decel: 4.0,
            quick_stop_decel: 10.0,
        },
    );
    m.begin_cycle(t0);
    m.on_frame(&sample(n, 1, t0));
    m.on_request(&ControlRequest::new(1, t0, 1, ControlRequestKind::Enable));
    m.cycle(&CycleTiming {
        now_ns: t0,
        ..Default::default()
    });
    m
}

fn controller_loop(n: usize) -> Histogram<u64> {
    let t0 = 1_000_000_000;
    let sizes: Vec<usize> = (0..n.div_ceil(MAX_AXES))
        .map(|i| (n - i * MAX_AXES).min(MAX_AXES))
        .collect();
    let mut machines: Vec<MachineController> =
        sizes.iter().map(|&m| holding_machine(m, t0)).collect();
    let mut h = new_histogram();
    for k in 2..CYCLES + WARMUP {
        let t_ns = t0 + k * 1_000_000;
        let timing = CycleTiming {
            sample_ns: t_ns,
            scheduled_ns: t_ns + 300_000,
            woke_ns: t_ns + 300_000,
            now_ns: t_ns + 300_010,
            ..Default::default()
        };
        let frames: Vec<MachineFrame> = sizes.iter().map(|&m| sample(m, k, t_ns)).collect();
        let t = monotonic_ns();
        for (m, f) in machines.iter_mut().zip(&frames) {
            m.begin_cycle(t_ns + 300_000);
            m.on_frame(f);
            std::hint::black_box(m.cycle(&timing).command);
        }
        let dt = monotonic_ns() - t;
        if k >= WARMUP {
            let _ = h.record(dt.max(1));
        }
    }
    // The figures are those of axes that ran their law to the end, not of stopped ones.
    for m in &machines {
        assert!(
            m.axes().iter().all(|a| a.state() == AxisState::Holding),
            "an axis left holding"
        );
    }
    h
}

/// X of the paper coupled to a rigid Y, then alternating flexible (own stiffness) and rigid
/// axes: a machine of `n` <= 16 axes.
fn machine_of(n: usize) -> Machine {
    let plants: Vec<AxisPlant> = (0..n)
        .map(|i| match i {
            0 if n > 1 => AxisPlant::Flexible {
                plant: PlantParams::default(),
                stiffness: StiffnessLaw::Coupled {
                    source: 1,
                    origin: 0.0,
                    offset: 0.0,
                },
            },
            i if i % 2 == 0 => AxisPlant::Flexible {
                plant: PlantParams::default(),
                stiffness: StiffnessLaw::OwnLoad,
            },
            _ => AxisPlant::Rigid(ipc_types::machine::RigidParams {
                mass: 120.0,
                viscous: 50.0,
                force_limit: 5000.0,
                stroke_min: 0.0,
                stroke_max: 0.5,
            }),
        })
        .collect();
    let positions: Vec<f64> = (0..n).map(|i| 0.1 + 0.01 * i as f64).collect();
    Machine::at_rest(&plants, &positions).expect("a valid machine")
}

fn io_loop(n: usize) -> Histogram<u64> {
    let groups = n.div_ceil(MAX_AXES);
    let mut machines: Vec<Machine> = (0..groups)
        .map(|g| machine_of((n - g * MAX_AXES).min(MAX_AXES)))
        .collect();
    let params = SensorParams {
        model: ipc_types::SensorModel::Realistic,
        ..SensorParams::default()
    };
    let mut sensors: Vec<Sensors> = (0..n).map(|_| Sensors::new(params, 0.9)).collect();
    let forces = [150.0; MAX_AXES];
    let mut acc = [(0.0, 0.0); MAX_AXES];
    let mut h = new_histogram();
    for k in 0..CYCLES + WARMUP {
        let t = monotonic_ns();
        for m in &mut machines {
            let len = m.len();
            for _ in 0..4 {
                m.advance(&forces[..len], 250e-6);
            }
        }
        let mut i = 0;
        for m in &machines {
            let len = m.len();
            m.accelerations(m.states(), &forces[..len], &mut acc[..len]);
            for (s, a) in m.states().iter().zip(&acc[..len]) {
                std::hint::black_box(sensors[i].sample(s, a.1));
                i += 1;
            }
        }
        let dt = monotonic_ns() - t;
        if k >= WARMUP {
            let _ = h.record(dt.max(1));
        }
        if k % 1000 == 0 {
            // Keep the axes near their stroke: rest again.
            machines = (0..groups)
                .map(|g| machine_of((n - g * MAX_AXES).min(MAX_AXES)))
                .collect();
        }
    }
    h
}

fn spec(name: &'static str) -> ServiceSpec {
    ServiceSpec {
        name,
        ..services::SENSOR
    }
}

/// (one service of 16 frames, 16 services of one frame)
fn message_layouts() -> (Histogram<u64>, Histogram<u64>) {
    let ns = NamespaceGuard::new("bench_axes").unwrap();
    let node = services::create_node(ns.config(), "bench").unwrap();
    let one = services::open::<MachineFrame>(&node, &spec("bench/machine_frames")).unwrap();
    let one_pub = services::publisher(&one).unwrap();
    let one_sub = services::subscriber(&one).unwrap();
    let many: Vec<_> = (0..MAX_AXES)
        .map(|i| {
            let name: &'static str = Box::leak(format!("bench/axis_{i}/sensor").into_boxed_str());
            services::open::<SensorFrame>(&node, &spec(name)).unwrap()
        })
        .collect();
    let many_pubs: Vec<_> = many
        .iter()
        .map(|s| services::publisher(s).unwrap())
        .collect();
    let many_subs: Vec<_> = many
        .iter()
        .map(|s| services::subscriber(s).unwrap())
        .collect();
    let mut h_one = new_histogram();
    let mut h_many = new_histogram();
    let mut sink = 0.0;
    for k in 0..CYCLES + WARMUP {
        let f = frame(k + 1, k * 1_000_000);
        let t = monotonic_ns();
        one_pub
            .loan_uninit()
            .unwrap()
            .write_payload(MachineFrame {
                axis_count: MAX_AXES as u32,
                axes: [f; MAX_AXES],
                ..MachineFrame::empty(f.seq, f.t_ns)
            })
            .send()
            .unwrap();
        while let Some(s) = one_sub.receive().unwrap() {
            sink += s.payload().axes[MAX_AXES - 1].x1;
        }
        let t_one = monotonic_ns() - t;
        let t = monotonic_ns();
        for p in &many_pubs {
            p.loan_uninit().unwrap().write_payload(f).send().unwrap();
        }
        for s in &many_subs {
            while let Some(x) = s.receive().unwrap() {
                sink += x.payload().x1;
            }
        }
        let t_many = monotonic_ns() - t;
        if k >= WARMUP {
            let _ = h_one.record(t_one.max(1));
            let _ = h_many.record(t_many.max(1));
        }
    }
    std::hint::black_box(sink);
    (h_one, h_many)
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let _ = flexaxis_rt::sched::pin_to_cpu(1);
    println!("## One loop for N axes: cost per 1 ms cycle, {CYCLES} cycles each\n");
    println!("| what | axes | p50 [us] | p99 [us] | p99.9 [us] | max [us] | p50 per axis [us] |");
    println!("|---|---|---|---|---|---|---|");
    for n in COUNTS {
        println!("{}", row("controller cycle logic", n, &controller_loop(n)));
    }
    for n in COUNTS {
        println!("{}", row("I/O loop physics and sensors", n, &io_loop(n)));
    }
    let (one, many) = message_layouts();
    println!(
        "\n## Sensor frames of 16 axes per cycle: publish + receive, {CYCLES} cycles ({} bytes per frame)\n",
        std::mem::size_of::<SensorFrame>()
    );
    println!("| layout | axes | p50 [us] | p99 [us] | p99.9 [us] | max [us] | p50 per axis [us] |");
    println!("|---|---|---|---|---|---|---|");
    println!("{}", row("one service, one sample of 16 frames", 16, &one));
    println!("{}", row("16 services, one frame each", 16, &many));
}
