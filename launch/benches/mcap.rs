//! Write-cost benchmark (not a test) of `run.mcap`: the recorder's MCAP writer fed a minute of a
//! three-axis machine at 1 kHz (180 000 records, varying like a move: sines, noise-like
//! latencies, a drive status change, one event per second), a chunk closed every second as the
//! recorder does, to a file in the temporary folder. Prints the records per second the writer
//! sustains in one thread, its cost per record and the bytes per record on disk; run with
//! `cargo bench -p flexaxis --bench mcap`.

use flexaxis::run::recorder::mcap_writer::{McapRecorder, McapSetup, TimeMapping};
use flexaxis::run::recorder::RecordedEvent;
use ipc_types::messages::{DriveStatus, EventKind, Telemetry};
use std::time::Instant;

const AXES: u8 = 3;
const SECONDS: u64 = 60;
const RATE_HZ: u64 = 1000;

fn record(cycle: u64, axis: u8, epoch: u64) -> Telemetry {
    let phase = cycle as f64 * 1e-3 * 2.0 + axis as f64;
    // A cheap deterministic scramble: latencies that do not repeat the way a sine does.
    let jitter = (cycle
        .wrapping_mul(6364136223846793005)
        .wrapping_add(axis as u64)
        >> 40)
        % 50_000;
    Telemetry {
        seq: cycle * AXES as u64 + axis as u64,
        t_ns: epoch + cycle * 1_000_000 + jitter,
        sample_ns: epoch + cycle * 1_000_000 - 250_000,
        cycle,
        axis,
        x1: 0.25 + 0.2 * phase.sin(),
        v1_est: 0.4 * phase.cos(),
        a2: -0.8 * phase.sin() + jitter as f64 * 1e-7,
        x2_true: 0.25 + 0.2 * phase.sin() - 1e-5 * phase.cos(),
        v2_true: 0.4 * phase.cos(),
        truth_valid: 1,
        x1_ref: 0.25 + 0.2 * phase.sin(),
        v1_ref: 0.4 * phase.cos(),
        a1_ref: -0.8 * phase.sin(),
        x2_ref: 0.25 + 0.2 * phase.sin(),
        u: 1500.0 * phase.cos() + jitter as f64 * 1e-3,
        laser: 0.25,
        laser_valid: cycle.is_multiple_of(4) as u8,
        wake_latency_ns: 20_000 + jitter,
        compute_ns: 15_000 + jitter / 10,
        period_ns: 1_000_000 + jitter,
        sensor_age_ns: 300_000 + jitter,
        e2e_ns: 600_000 + jitter,
        held_cmd_age_ns: jitter / 2,
        loop_latency_ns: 700_000 + jitter,
        plan_id: (cycle / 2000) as u32 + 1,
        plan_index: (cycle % 2000) as u32,
        fresh: 1,
        drive_status: DriveStatus::ENABLED
            | if cycle > 50_000 {
                DriveStatus::SATURATED
            } else {
                0
            },
        ..Telemetry::default()
    }
}

fn main() {
    let epoch = 1_000_000_000u64;
    let path =
        std::env::temp_dir().join(format!("flexaxis-mcap-bench-{}.mcap", std::process::id()));
    let setup = McapSetup {
        axes: (0..AXES)
            .map(|a| ["x", "y", "z"][a as usize].to_string())
            .collect(),
        run_toml: "[runtime]\n".into(),
        budget_json: None,
        run_epoch_ns: epoch,
        time: TimeMapping::now(),
    };
    let records: Vec<Telemetry> = (1..=SECONDS * RATE_HZ)
        .flat_map(|c| (0..AXES).map(move |a| record(c, a, epoch)))
        .collect();
    let file = std::io::BufWriter::with_capacity(1 << 16, std::fs::File::create(&path).unwrap());
    let mut w = McapRecorder::create(file, &setup).unwrap();
    let started = Instant::now();
    for (i, t) in records.iter().enumerate() {
        w.record(t);
        if t.axis == AXES - 1 && t.cycle % RATE_HZ == 0 {
            let e = RecordedEvent {
                seq: i as u64,
                axis: "x".into(),
                t_s: t.cycle as f64 * 1e-3,
                cycle: t.cycle,
                kind: EventKind::LawChanged,
                value: 1.0,
                limit: 0.0,
            };
            w.event(&e, t.t_ns);
            w.flush();
        }
    }
    let counts = w.finish();
    let elapsed = started.elapsed().as_secs_f64();
    let bytes = std::fs::metadata(&path).unwrap().len();
    let n = records.len() as f64;
    println!("| what | value |");
    println!("|---|---|");
    println!(
        "| records (3 axes x 1 kHz x {SECONDS} s) | {} |",
        records.len()
    );
    println!(
        "| messages written / unwritten | {} / {} |",
        counts.messages, counts.unwritten
    );
    println!("| writer time | {elapsed:.3} s |");
    println!("| records per second sustained | {:.0} |", n / elapsed);
    println!("| cost per record | {:.2} us |", elapsed / n * 1e6);
    println!("| file | {bytes} B |");
    println!("| bytes per record on disk | {:.1} |", bytes as f64 / n);
    println!(
        "| a day of this machine at 1 kHz | {:.1} GB |",
        bytes as f64 / SECONDS as f64 * 86_400.0 / 1e9
    );
    std::fs::remove_file(&path).unwrap();
}
