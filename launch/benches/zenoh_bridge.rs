//! The Zenoh bridge measured in one real run on this host (`cargo bench -p flexaxis --bench
//! zenoh_bridge`): a system measurement, not a micro-benchmark, so it is a plain program.
//!
//! 1. `flexaxis run --zenoh` of the single-axis launch file on a free loopback port;
//! 2. delivery: `flexaxis monitor` for `DELIVERY_S` at the full 1 kHz: records received, lost
//!    (sequence gaps), delivery delay p50/p99/max (record instant to arrival, same host);
//! 3. cost to the controller: with a monitor subscribed at full rate, the bridge process runs and
//!    is stopped (SIGSTOP/SIGCONT) in alternating windows of `WINDOW_S` (as the soak alternates
//!    its turns), and the controller's wake-up latency and compute time of `trace.csv`'s records
//!    are split by window (the first `SETTLE_S` of each window left out): p50/p99 with the bridge
//!    on and off.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const EXE: &str = env!("CARGO_BIN_EXE_flexaxis");
const DELIVERY_S: u64 = 10;
const WINDOW_S: f64 = 5.0;
const WINDOWS: usize = 24;
const SETTLE_S: f64 = 0.5;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid timespec pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn monitor(endpoint: &str, seconds: u64, json: &Path) -> Child {
    Command::new(EXE)
        .args(["monitor", "--connect", endpoint, "--quiet", "--duration"])
        .arg(seconds.to_string())
        .arg("--json")
        .arg(json)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start the monitor")
}

fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// The pid of the run's bridge (`flexaxis proc bridge ... --run-dir DIR`).
fn bridge_pid(run_dir: &Path) -> Option<i32> {
    let dir = run_dir.display().to_string();
    for e in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<String> = cmd
            .split(|b| *b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        if args.windows(2).any(|w| w[0] == "proc" && w[1] == "bridge")
            && args.iter().any(|a| a.contains(&dir))
        {
            return Some(pid);
        }
    }
    None
}

fn percentile(v: &mut [u64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_unstable();
    v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1] as f64 * 1e-3
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        // `cargo bench -- --list` / `cargo test --benches`: nothing to list, nothing run.
        return;
    }
    let tmp = std::env::temp_dir().join(format!("fx_zenoh_bench_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).unwrap();
    let port = free_port();
    // FLEXAXIS_BENCH_TELEMETRY_EVERY=N: the bridge publishes every N-th record.
    let every: u32 = std::env::var("FLEXAXIS_BENCH_TELEMETRY_EVERY")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    let launch = format!(
        "{}\n[zenoh]\nmachine = \"bench\"\nlisten = [\"tcp/127.0.0.1:{port}\"]\ntelemetry_every = {every}\n",
        include_str!("../launch.toml")
    );
    let launch_path = tmp.join("launch.toml");
    std::fs::write(&launch_path, launch).unwrap();
    let run_dir: PathBuf = tmp.join("run");
    let total_s = DELIVERY_S as f64 + WINDOW_S * WINDOWS as f64 + 20.0;
    let mut run = Command::new(EXE)
        .arg("run")
        .arg(&launch_path)
        .args([
            "--zenoh",
            "--timing",
            "tolerant",
            "--quiet",
            "--resume-after-stop",
        ])
        .arg("--duration")
        .arg(format!("{total_s:.0}"))
        .arg("--out")
        .arg(&run_dir)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start the run");
    let endpoint = format!("tcp/127.0.0.1:{port}");

    let probe = tmp.join("probe.json");
    let until = Instant::now() + Duration::from_secs(60);
    while !monitor(&endpoint, 1, &probe).wait().unwrap().success() {
        assert!(Instant::now() < until, "no bridge within 60 s");
        std::thread::sleep(Duration::from_millis(300));
    }
    let delivery = tmp.join("delivery.json");
    assert!(monitor(&endpoint, DELIVERY_S, &delivery)
        .wait()
        .unwrap()
        .success());
    let d = read_json(&delivery);

    let pid = bridge_pid(&run_dir).expect("the bridge's pid");
    let epoch_ns = d["run_epoch_ns"].as_u64().unwrap();
    let watching = tmp.join("watching.json");
    let mut watcher = monitor(&endpoint, (WINDOW_S * WINDOWS as f64) as u64 + 5, &watching);
    std::thread::sleep(Duration::from_secs(2));
    let mut windows = Vec::new();
    for w in 0..WINDOWS {
        let on = w % 2 == 0;
        // SAFETY: signals to the bridge process found above.
        unsafe { libc::kill(pid, if on { libc::SIGCONT } else { libc::SIGSTOP }) };
        let from = (monotonic_ns() - epoch_ns) as f64 * 1e-9;
        std::thread::sleep(Duration::from_secs_f64(WINDOW_S));
        let to = (monotonic_ns() - epoch_ns) as f64 * 1e-9;
        windows.push((on, from + SETTLE_S, to));
    }
    unsafe { libc::kill(pid, libc::SIGCONT) };
    let _ = watcher.wait();
    unsafe { libc::kill(run.id() as i32, libc::SIGINT) };
    let status = run.wait().unwrap();

    let trace = std::fs::read_to_string(run_dir.join("trace.csv")).unwrap();
    let mut lines = trace.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
    let (t_col, wake_col, compute_col) = (col("t"), col("wake_latency_ns"), col("compute_ns"));
    let (mut wake, mut compute) = ([Vec::new(), Vec::new()], [Vec::new(), Vec::new()]);
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        let Ok(t) = f[t_col].parse::<f64>() else {
            continue;
        };
        if let Some((on, _, _)) = windows.iter().find(|(_, a, b)| t >= *a && t < *b) {
            let i = usize::from(*on);
            if let Ok(v) = f[wake_col].parse::<u64>() {
                wake[i].push(v);
            }
            if let Ok(v) = f[compute_col].parse::<u64>() {
                compute[i].push(v);
            }
        }
    }
    println!("# Zenoh bridge on this host, telemetry_every = {every} (run exit {status})");
    println!(
        "delivery over {DELIVERY_S} s at {} Hz on loopback: {} records received, {} lost; delay p50 {:.0} us, p99 {:.0} us, max {:.0} us",
        1000 / every, d["axes"]["x"]["received"], d["axes"]["x"]["lost"],
        d["delay_p50_us"].as_f64().unwrap_or(f64::NAN),
        d["delay_p99_us"].as_f64().unwrap_or(f64::NAN),
        d["delay_max_us"].as_f64().unwrap_or(f64::NAN)
    );
    println!("| bridge | records | wake p50 [us] | wake p99 [us] | compute p50 [us] | compute p99 [us] |");
    println!("|---|---|---|---|---|---|");
    let mut p99 = [0.0; 2];
    for (i, name) in [(1usize, "on"), (0, "off")] {
        let n = wake[i].len();
        p99[i] = percentile(&mut wake[i], 0.99);
        println!(
            "| {name} | {n} | {:.1} | {:.1} | {:.2} | {:.2} |",
            percentile(&mut wake[i], 0.5),
            p99[i],
            percentile(&mut compute[i], 0.5),
            percentile(&mut compute[i], 0.99)
        );
    }
    println!(
        "wake-up p99 with the bridge on / off: {:.3} ({:+.1} %)",
        p99[1] / p99[0],
        (p99[1] / p99[0] - 1.0) * 100.0
    );
    let _ = std::fs::remove_dir_all(&tmp);
}
