//! The campaign's timing profile: whether this host can hold the configured timing limits, and
//! the widened limits it runs with when it cannot.
//!
//! A fault campaign checks reactions. On a host that stalls both CPUs for tens of ms (a shared
//! VM, a kernel without PREEMPT_RT) a 5 ms drive watchdog trips by itself, and every run ends
//! in a quick stop whatever was injected. Before the campaign a probe measures the host (the
//! controller's period, CPU and priority, [`PROBE_S`] seconds); when its worst wake-up exceeds
//! a tenth of the drive watchdog the limits a host stall trips are widened ([`widen`]) and the table
//! says so: the drive watchdog, the stale-frame limit and the deadline misses in a row. No law's
//! jitter budget is ever widened: each stays at most its stability margin / safety factor (the
//! budget refuses more), and a host stall that breaks it degrades or stops the axis as it would
//! on any host.

use flexaxis_rt::clock::Periodic;
use ipc_types::Config;
use serde::Serialize;

/// The profile's file in a run or campaign folder.
pub const PROFILE_FILE: &str = "timing.json";
/// Length of the host probe, s.
pub const PROBE_S: f64 = 3.0;
/// Drive watchdog of the widened profile, ms (host stalls of up to ~60 ms were seen on VMs).
pub const TOLERANT_WATCHDOG_MS: f64 = 100.0;
/// Stale-frame limit of the widened profile, us.
pub const TOLERANT_STALE_US: f64 = 50_000.0;
/// Deadline misses in a row that stop the axis in the widened profile.
pub const TOLERANT_MAX_MISSES: u32 = 100;
/// Load excursion accepted for a fault the axis rides through in the widened profile, m: the
/// host's own stalls (the I/O process missing 5-15 ms while the axis moves at up to 2 m/s)
/// cause excursions of tens of mm without any fault.
pub const TOLERANT_RIDE_THROUGH_EXCURSION_M: f64 = 0.05;

/// What the user asked for (`flexaxis faults --timing`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TimingMode {
    /// Probe the host; widen the limits only if its worst wake-up exceeds a tenth of the watchdog.
    Auto,
    /// The launch file's limits, whatever the host.
    Strict,
    /// The widened limits, whatever the host.
    Tolerant,
}

/// The host probe's result.
#[derive(Debug, Clone, Serialize)]
pub struct HostProbe {
    pub cycles: u64,
    pub wake_p50_us: f64,
    pub wake_p99_us: f64,
    pub wake_max_us: f64,
    /// SCHED_FIFO was granted to the probe thread.
    pub fifo: bool,
    pub cpu: Option<usize>,
}

/// The profile a campaign runs with.
#[derive(Debug, Clone, Serialize)]
pub struct TimingProfile {
    /// "strict" or "tolerant".
    pub profile: &'static str,
    /// Why (the probe's figures, or the user's choice).
    pub reason: String,
    pub probe: Option<HostProbe>,
    pub watchdog_ms: f64,
    pub sensor_stale_us: f64,
    pub max_consecutive_misses: u32,
    /// Load excursion accepted for a fault the axis rides through, m.
    pub ride_through_m: f64,
}

/// Sleeps on absolute 1 kHz deadlines (the controller's loop without its work) on `cpu` at
/// SCHED_FIFO `priority` for `seconds`, and returns the wake-up latencies.
pub fn probe(cpu: Option<usize>, priority: i32, period_ns: u64, seconds: f64) -> HostProbe {
    let cycles = ((seconds * 1e9) as u64 / period_ns.max(1)).max(1);
    let handle = std::thread::Builder::new()
        .name("host-probe".into())
        .spawn(move || {
            if let Some(c) = cpu {
                let _ = flexaxis_rt::sched::pin_to_cpu(c);
            }
            let fifo = priority > 0 && flexaxis_rt::sched::set_fifo(priority).is_ok();
            let mut hist = hdrhistogram::Histogram::<u64>::new_with_max(10_000_000_000, 3)
                .expect("histogram bounds are valid");
            let mut clock = Periodic::new(period_ns);
            for _ in 0..cycles {
                let wake = clock.wait();
                let _ = hist.record(wake.latency_ns().max(1));
            }
            (hist, fifo)
        });
    let (hist, fifo) = match handle.map(|h| h.join()) {
        Ok(Ok(r)) => r,
        _ => (
            hdrhistogram::Histogram::<u64>::new(3).expect("valid"),
            false,
        ),
    };
    HostProbe {
        cycles: hist.len(),
        wake_p50_us: hist.value_at_quantile(0.5) as f64 * 1e-3,
        wake_p99_us: hist.value_at_quantile(0.99) as f64 * 1e-3,
        wake_max_us: hist.max() as f64 * 1e-3,
        fifo,
        cpu,
    }
}

/// Worst wake-up of the probe, as a fraction of the drive watchdog, beyond which the host is
/// taken to trip the watchdog by itself: a few seconds of probing see only the frequent part
/// of the tail (this VM: 2 ms in one 3 s probe, 21 ms in a 10 s cyclictest), hence a factor 10.
pub const PROBE_MAX_FRACTION_OF_WATCHDOG: f64 = 0.1;

/// Whether a host with this probe trips the watchdog `watchdog_ms` by itself.
pub fn host_trips_watchdog(p: &HostProbe, watchdog_ms: f64) -> bool {
    p.wake_max_us * 1e-3 > PROBE_MAX_FRACTION_OF_WATCHDOG * watchdog_ms
}

/// `cfg` with the limits a host stall trips widened (never narrowed): drive watchdog, stale
/// frames and the deadline misses in a row. The laws' budgets are left alone: a margin is not a
/// host's to widen.
pub fn widen(cfg: &Config) -> Config {
    let mut c = *cfg;
    widen_sections(&mut c.runtime, &mut c.budget);
    c
}

/// [`widen`] on the sections every launch file has, whatever its form.
fn widen_sections(
    runtime: &mut ipc_types::config::RuntimeSection,
    budget: &mut ipc_types::config::BudgetSection,
) {
    runtime.watchdog_ms = runtime.watchdog_ms.max(TOLERANT_WATCHDOG_MS);
    runtime.sensor_stale_us = runtime.sensor_stale_us.max(TOLERANT_STALE_US);
    budget.max_consecutive_misses = budget.max_consecutive_misses.max(TOLERANT_MAX_MISSES);
}

/// [`choose`] for a launch file of either form (a machine's sections are widened as one
/// axis's are).
pub fn choose_for_launch(
    mode: TimingMode,
    file: &ipc_types::machine_config::LaunchFile,
) -> anyhow::Result<(TimingProfile, ipc_types::machine_config::LaunchFile)> {
    use ipc_types::machine_config::LaunchFile;
    Ok(match file {
        LaunchFile::Single(cfg) => {
            let (p, c) = choose(mode, cfg);
            (p, LaunchFile::Single(c))
        }
        LaunchFile::Machine(f) => {
            let resolved = f.resolve()?;
            let probe_cfg = Config {
                runtime: f.runtime,
                budget: f.budget,
                controller: ipc_types::config::ControllerSection {
                    rate_hz: resolved.rate_hz(),
                    ..Config::default().controller
                },
                ..Config::default()
            };
            let (p, widened) = choose(mode, &probe_cfg);
            let mut f = f.clone();
            f.runtime = widened.runtime;
            f.budget = widened.budget;
            (p, LaunchFile::Machine(f))
        }
    })
}

/// Chooses the profile for `mode` (probing the host for `Auto`) and returns it with the
/// configuration to run.
pub fn choose(mode: TimingMode, cfg: &Config) -> (TimingProfile, Config) {
    let probe_result = (mode == TimingMode::Auto).then(|| {
        let period_ns = (1e9 / cfg.controller.rate_hz) as u64;
        probe(
            cfg.runtime.controller.cpu,
            cfg.runtime.controller.priority,
            period_ns,
            PROBE_S,
        )
    });
    let (tolerant, reason) = match (&probe_result, mode) {
        (_, TimingMode::Strict) => (false, "--timing strict".to_string()),
        (_, TimingMode::Tolerant) => (true, "--timing tolerant".to_string()),
        (Some(p), _) => {
            let trips = host_trips_watchdog(p, cfg.runtime.watchdog_ms);
            let figures = format!(
                "host probe {:.0} s on CPU {:?}{}: wake-up p50 {:.0} us, p99 {:.0} us, max {:.1} ms",
                PROBE_S,
                p.cpu,
                if p.fifo { " at SCHED_FIFO" } else { " (SCHED_FIFO refused)" },
                p.wake_p50_us,
                p.wake_p99_us,
                p.wake_max_us * 1e-3
            );
            if trips {
                (
                    true,
                    format!(
                        "{figures} > a tenth of the drive watchdog ({} ms): this host stalls beyond what the launch file's limits allow",
                        cfg.runtime.watchdog_ms
                    ),
                )
            } else {
                (false, format!("{figures}: the launch file's limits hold"))
            }
        }
        (None, TimingMode::Auto) => unreachable!("Auto always probes"),
    };
    let run_cfg = if tolerant { widen(cfg) } else { *cfg };
    (
        TimingProfile {
            profile: if tolerant { "tolerant" } else { "strict" },
            reason,
            probe: probe_result,
            watchdog_ms: run_cfg.runtime.watchdog_ms,
            sensor_stale_us: run_cfg.runtime.sensor_stale_us,
            max_consecutive_misses: run_cfg.budget.max_consecutive_misses,
            ride_through_m: if tolerant {
                TOLERANT_RIDE_THROUGH_EXCURSION_M
            } else {
                super::verdict::RIDE_THROUGH_EXCURSION_M
            },
        },
        run_cfg,
    )
}

impl TimingProfile {
    /// One paragraph for the table's header.
    pub fn describe(&self) -> String {
        let limits = format!(
            "drive watchdog {} ms, stale frames {} us, {} deadline misses in a row, ride-through load excursion (fault campaign) {} mm",
            self.watchdog_ms,
            self.sensor_stale_us,
            self.max_consecutive_misses,
            self.ride_through_m * 1e3
        );
        if self.profile == "tolerant" {
            format!(
                "Timing profile **tolerant** ({}). Limits widened to: {limits}. Every law keeps its jitter budget, its stability margin / safety factor.",
                self.reason
            )
        } else {
            format!("Timing profile **strict** ({}): {limits}.", self.reason)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn widening_never_narrows_and_leaves_every_budget_alone() {
        let mut cfg = Config::default();
        cfg.runtime.watchdog_ms = 500.0;
        cfg.budget.accfb_max_us = Some(900.0);
        let w = widen(&cfg);
        assert_eq!(w.runtime.watchdog_ms, 500.0);
        assert_eq!(w.runtime.sensor_stale_us, TOLERANT_STALE_US);
        assert_eq!(w.budget.industrial_max_us, None);
        assert_eq!(w.budget.accfb_max_us, Some(900.0));
        assert_eq!(w.budget.safety_factor, cfg.budget.safety_factor);
        w.validate().expect("the widened configuration is valid");
        let d = widen(&Config::default());
        assert_eq!(d.runtime.watchdog_ms, TOLERANT_WATCHDOG_MS);
    }

    #[test]
    fn a_stall_over_half_the_watchdog_trips_it() {
        let p = |max_us: f64| HostProbe {
            cycles: 1000,
            wake_p50_us: 20.0,
            wake_p99_us: 50.0,
            wake_max_us: max_us,
            fifo: true,
            cpu: Some(1),
        };
        // An RT-patched controller's worst wake-up is some 10-150 us.
        assert!(!host_trips_watchdog(&p(150.0), 5.0));
        assert!(host_trips_watchdog(&p(600.0), 5.0));
    }

    #[test]
    fn the_probe_measures_wake_ups() {
        // Normal priority, any CPU: what any machine grants. Asserts what it recorded, not how
        // late the wake-ups were.
        let p = probe(None, 0, 1_000_000, 0.05);
        assert_eq!(p.cycles, 50);
        assert!(!p.fifo);
        assert!(p.wake_max_us >= p.wake_p50_us && p.wake_p50_us > 0.0);
    }
}
