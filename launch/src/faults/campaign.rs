//! The fault campaign: each scenario is one short run (one work cycle, ended by the injector
//! once the fault's consequences are observed) in its own namespace and folder; the verdicts go
//! to a table printed and written to `DIR/faults.md` and `DIR/faults.json`.
//!
//! The launcher-kill scenario cannot run inside this process (it kills the launcher): it starts
//! `flexaxis run --faults` as a child, lets it kill itself, then checks that every process it
//! had started is gone within [`ORPHAN_TIMEOUT`], that they left no file of the namespace (the
//! last of them removes it: `ipc_types::services::clean_up_if_launcher_gone`) and that the
//! stale-namespace clean-up of the next launcher ([`crate::run::stale`]) finds nothing left.

use super::catalogue::Entry;
use super::host::TimingProfile;
use super::inject::{process_alive, PIDS_FILE};
use super::verdict::{self, Judging, Row, RunResult, Verdict};
use crate::run::{self, stale, RunRequest};
use anyhow::Context;
use ipc_types::faults::{Evidence, FaultSite, Reaction, Scenario};
use ipc_types::{services, Config};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Exit code of a campaign without a failed row but with inconclusive or skipped ones.
pub const EXIT_INCONCLUSIVE: u8 = 3;

/// Bound on the children's exit after the launcher was killed.
pub const ORPHAN_TIMEOUT: Duration = Duration::from_secs(10);

/// Runs one scenario (all its faults in one run) and judges each fault. `on_wire`: over the
/// EtherCAT backend on the virtual drive (a scenario with a fault of the wire always is).
pub fn run_scenario(
    name: &str,
    scenario: &Scenario,
    on_wire: bool,
    c: &Campaign,
) -> anyhow::Result<Vec<Row>> {
    let (cfg, profile, out, exe) = (c.cfg, c.profile, c.out, c.exe);
    let dir = out.join(name);
    let on_wire = on_wire || scenario.at_site(FaultSite::VirtualDrive).next().is_some();
    if on_wire {
        if let Err(why) = flexaxis_virtual_drive::link::require_root() {
            return Ok(scenario
                .faults
                .iter()
                .map(|f| {
                    let mut row = Row::new(f);
                    row.fault = if scenario.faults.len() == 1 {
                        name.to_string()
                    } else {
                        f.name.clone()
                    };
                    row.reaction = "not run";
                    row.note = format!(
                        "runs over the wire on the virtual drive, which needs a veth pair: {why}"
                    );
                    row.set(Verdict::Skipped);
                    row
                })
                .collect());
        }
    }
    if scenario
        .faults
        .iter()
        .any(|f| f.kind.spec().evidence == Evidence::LeftBehind)
    {
        services::create_private_dir(&dir)?;
        std::fs::write(dir.join("scenario.toml"), scenario.to_toml_string())?;
        std::fs::write(
            dir.join(super::host::PROFILE_FILE),
            serde_json::to_string_pretty(profile)? + "\n",
        )?;
        return launcher_kill(name, scenario, profile, &dir, exe);
    }
    let mut req = RunRequest::new(*cfg, dir.clone(), exe.to_path_buf());
    req.cycles = Some(1);
    req.timing = Some(profile.clone());
    if on_wire {
        req.io = crate::run::IoChoice {
            backend: Some(ipc_types::ethercat::IoBackend::Ethercat),
            interface: None,
            virtual_drive: true,
        };
    }
    // The run claims its (new) folder; the scenario's copy goes beside its files after it.
    let result = match run::run_with_faults(req, Some(scenario.clone())) {
        Ok(o) => RunResult::Ended {
            outcome: o.describe(),
        },
        Err(e) => RunResult::Refused {
            error: format!("{e:#}"),
        },
    };
    services::create_private_dir(&dir)?;
    std::fs::write(dir.join("scenario.toml"), scenario.to_toml_string())?;
    Ok(scenario
        .faults
        .iter()
        .map(|f| verdict::judge(&dir, f, &result, &Judging::new(cfg, profile.ride_through_m)))
        .collect())
}

fn launcher_kill(
    name: &str,
    scenario: &Scenario,
    profile: &TimingProfile,
    dir: &Path,
    exe: &Path,
) -> anyhow::Result<Vec<Row>> {
    let fault = &scenario.faults[0];
    let file = dir.join("scenario.toml");
    let run_dir = dir.join("run");
    let started = Instant::now();
    let status = std::process::Command::new(exe)
        .args([
            "run",
            "--quiet",
            "--cycles",
            "1",
            "--timing",
            profile.profile,
        ])
        .arg("--faults")
        .arg(&file)
        .arg("--out")
        .arg(&run_dir)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(dir.join("launcher.log"))?)
        .status()
        .context("starting the launcher to kill")?;
    let killed_at = Instant::now();
    let mut row = Row::new(fault);
    row.fault = name.to_string();
    use std::os::unix::process::ExitStatusExt;
    if status.signal() != Some(libc::SIGKILL) {
        let outcome = format!(
            "the launcher was not killed ({status}) after {:.1} s",
            started.elapsed().as_secs_f64()
        );
        // A launcher that ended on its own before the onset (its axis faulted on a host stall)
        // could not be killed: the attempt tells nothing. One that ran past it and lived fails.
        match verdict::not_injected(&run_dir, fault, &outcome) {
            Some(why) => {
                row.reaction = "not injected";
                row.note = why;
                row.set(Verdict::Inconclusive);
            }
            None => {
                row.note = outcome;
                row.set(Verdict::Fail);
            }
        }
        return Ok(vec![row]);
    }
    let pids: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join(PIDS_FILE))?)?;
    let children: Vec<(String, i32, Option<u64>)> = pids["children"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|c| {
                    (
                        c["role"].as_str().unwrap_or("?").to_string(),
                        c["pid"].as_i64().unwrap_or(0) as i32,
                        c["start_time"].as_u64(),
                    )
                })
                .collect()
        })
        .unwrap_or_default();
    let namespace = pids["namespace"].as_str().unwrap_or("").to_string();
    let root = PathBuf::from(pids["root"].as_str().unwrap_or(""));
    let mut left: Vec<String> = Vec::new();
    while killed_at.elapsed() < ORPHAN_TIMEOUT {
        left = children
            .iter()
            .filter(|(_, pid, st)| process_alive(*pid, *st))
            .map(|(r, pid, _)| format!("{r} {pid}"))
            .collect();
        if left.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let gone_ms = killed_at.elapsed().as_secs_f64() * 1e3;
    let before = services::leftover_files_in(&namespace, &root).len();
    let cleaned = stale::clean_if_dead(&namespace, &root);
    let after = services::leftover_files_in(&namespace, &root);
    row.detected_after_ms = Some(gone_ms);
    row.detected_by = "parent-death signal".into();
    // Nothing left once the children are gone (the last of them removes the run's shared
    // memory), and the next launcher's stale clean-up would have had nothing to do either.
    let ok = left.is_empty()
        && children.len() == 3
        && before == 0
        && after.is_empty()
        && cleaned.is_some();
    row.reaction = if ok {
        Reaction::Shutdown.name()
    } else {
        "left behind"
    };
    row.note = format!(
        "{} children exited; {before} shared-memory file(s) left by the killed launcher, {} after the stale clean-up{}",
        children.len() - left.len(),
        after.len(),
        if left.is_empty() { String::new() } else { format!("; STILL RUNNING: {}", left.join(", ")) }
    );
    row.set(if ok && fault.expect == Reaction::Shutdown {
        Verdict::Pass
    } else {
        Verdict::Fail
    });
    Ok(vec![row])
}

/// Attempts of a scenario whose run could not tell (inconclusive: the first move never started,
/// the host broke the budget during a fault that is not about timing, a degrade row not on
/// acceleration feedback at the onset).
pub const DEFAULT_ATTEMPTS: u32 = 3;

/// How a campaign runs its entries.
pub struct Campaign<'a> {
    pub cfg: &'a Config,
    pub profile: &'a TimingProfile,
    pub out: &'a Path,
    pub exe: &'a Path,
    /// Runs of a scenario at most, while it is inconclusive.
    pub attempts: u32,
}

/// Runs every entry, returns the rows.
pub fn run_entries(entries: &[Entry], c: &Campaign) -> anyhow::Result<Vec<Row>> {
    let out = c.out;
    let mut rows = Vec::new();
    for (i, e) in entries.iter().enumerate() {
        tracing::info!(
            scenario = e.name(),
            number = i + 1,
            of = entries.len(),
            "fault scenario"
        );
        let mut attempt = 1;
        let mut these = run_scenario(e.name(), &e.scenario, e.on_wire, c)?;
        while attempt < c.attempts && these.iter().any(|r| r.verdict == Verdict::Inconclusive) {
            attempt += 1;
            tracing::warn!(
                scenario = e.name(),
                attempt,
                notes = %these
                    .iter()
                    .map(|r| r.note.as_str())
                    .collect::<Vec<_>>()
                    .join("; "),
                "inconclusive: running again"
            );
            let _ = std::fs::remove_dir_all(out.join(e.name()));
            these = run_scenario(e.name(), &e.scenario, e.on_wire, c)?;
        }
        if attempt > 1 {
            for r in these.iter_mut() {
                r.note = format!("{} (attempt {attempt})", r.note).trim().to_string();
            }
        }
        rows.extend(these);
        if let Some(r) = rows.last() {
            tracing::info!(
                fault = %r.fault,
                reaction = %r.reaction,
                expected = %r.expect,
                verdict = r.verdict.name(),
                "fault verdict"
            );
        }
    }
    Ok(rows)
}

fn opt(v: Option<f64>, scale: f64, digits: usize) -> String {
    v.map_or("-".into(), |x| format!("{:.*}", digits, x * scale))
}

/// The table in Markdown.
pub fn markdown(rows: &[Row]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "| fault | kind | detected after [ms] | detected by | reaction | expected | peak load excursion [mm] | peak force [N] | travel to rest / expected [mm] | verdict | note |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r.fault,
            r.kind,
            opt(r.detected_after_ms, 1.0, 1),
            r.detected_by,
            r.reaction,
            r.expect,
            opt(r.peak_excursion_m, 1e3, 3),
            opt(r.peak_force_n, 1.0, 0),
            match (r.travel_m, r.expected_travel_m) {
                (None, None) => "-".to_string(),
                (t, e) => format!("{} / {}", opt(t, 1e3, 0), opt(e, 1e3, 0)),
            },
            match r.verdict {
                Verdict::Pass => "PASS",
                Verdict::Fail => "**FAIL**",
                Verdict::Inconclusive => "*inconclusive*",
                Verdict::Skipped => "*skipped*",
            },
            r.note.replace('|', "/")
        );
    }
    s
}

/// How many rows got each verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Counts {
    pub pass: usize,
    pub fail: usize,
    pub inconclusive: usize,
    pub skipped: usize,
}

/// The rows' verdict counts.
pub fn counts(rows: &[Row]) -> Counts {
    let n = |v: Verdict| rows.iter().filter(|r| r.verdict == v).count();
    Counts {
        pass: n(Verdict::Pass),
        fail: n(Verdict::Fail),
        inconclusive: n(Verdict::Inconclusive),
        skipped: n(Verdict::Skipped),
    }
}

/// The counts line of the table.
pub fn summary_line(rows: &[Row]) -> String {
    let c = counts(rows);
    format!(
        "{} faults: {} pass, {} fail, {} inconclusive, {} skipped (an inconclusive row is one the host spoiled in every attempt, a skipped one could not run here: never a pass).",
        rows.len(),
        c.pass,
        c.fail,
        c.inconclusive,
        c.skipped
    )
}

/// The table's header: the timing profile and what it means for the faults.
fn header(profile: &TimingProfile) -> String {
    if profile.profile == "tolerant" {
        format!(
            "{} The watchdog-timed faults last three watchdog times; detection times scale with these limits.",
            profile.describe()
        )
    } else {
        profile.describe()
    }
}

/// Writes `faults.md`, `faults.json` (the rows) and `timing.json` (the profile) in `out`.
pub fn write(out: &Path, rows: &[Row], profile: &TimingProfile) -> anyhow::Result<()> {
    let text = format!(
        "# Fault campaign\n\n{}\n\n{}\n\n{}",
        summary_line(rows),
        header(profile),
        markdown(rows)
    );
    std::fs::write(out.join("faults.md"), text)?;
    let json = serde_json::json!({
        "counts": counts(rows),
        "rows": rows,
    });
    std::fs::write(
        out.join("faults.json"),
        serde_json::to_string_pretty(&json)? + "\n",
    )?;
    std::fs::write(
        out.join(super::host::PROFILE_FILE),
        serde_json::to_string_pretty(profile)? + "\n",
    )?;
    Ok(())
}

/// `flexaxis faults`: exit 0 when every verdict passes, 1 otherwise.
pub fn command(args: crate::cli::FaultsArgs) -> anyhow::Result<std::process::ExitCode> {
    use super::catalogue;
    if args.list {
        use std::io::Write as _;
        let mut stdout = std::io::stdout().lock();
        for e in catalogue::all() {
            let f = e.fault();
            // A closed pipe (`| head`) ends the listing, not the program with a panic.
            if writeln!(
                stdout,
                "{:<22} {:<22} expect {:<16} {}{}",
                e.name(),
                f.kind.name(),
                f.expect.name(),
                if e.on_wire {
                    "[over the wire, root] "
                } else {
                    ""
                },
                e.detected_by
            )
            .is_err()
            {
                break;
            }
        }
        return Ok(std::process::ExitCode::SUCCESS);
    }
    let launch_cfg = run::load_single_axis_launch(args.launch.as_deref())?;
    if !args.all && args.scenario.is_empty() && args.file.is_none() {
        anyhow::bail!("give --scenario NAME, --all or --file FILE (or --list)");
    }
    for name in &args.scenario {
        if catalogue::find(name).is_none() {
            anyhow::bail!("unknown scenario `{name}` (see `flexaxis faults --list`)");
        }
    }
    if args.timing == super::host::TimingMode::Auto {
        tracing::info!(
            probe_s = super::host::PROBE_S,
            "probing the host: can it hold the launch file's timing limits?"
        );
    }
    let (profile, cfg) = super::host::choose(args.timing, &launch_cfg);
    tracing::info!(profile = %header(&profile), "timing profile");
    let catalogue_now = catalogue::all_for_watchdog(cfg.runtime.watchdog_ms * 1e-3);
    let mut entries: Vec<Entry> = Vec::new();
    if args.all {
        entries = catalogue_now.clone();
    }
    for name in &args.scenario {
        entries.extend(catalogue_now.iter().filter(|e| e.name() == name).cloned());
    }
    let file = match &args.file {
        Some(p) => {
            Some(Scenario::load(p).with_context(|| format!("fault scenario {}", p.display()))?)
        }
        None => None,
    };
    let out = args.out.clone().unwrap_or_else(|| {
        let d = run::default_out_dir();
        d.with_file_name(
            d.file_name()
                .map(|n| n.to_string_lossy().replace("run-", "faults-"))
                .unwrap_or_else(|| "faults".into()),
        )
    });
    // A campaign folder belongs to one campaign, as a run folder to one run.
    let out = run::claim_run_dir(&out)?;
    let exe = std::env::current_exe().context("locating the flexaxis executable")?;
    let started = Instant::now();
    let campaign = Campaign {
        cfg: &cfg,
        profile: &profile,
        out: &out,
        exe: &exe,
        attempts: args.attempts,
    };
    let mut rows = run_entries(&entries, &campaign)?;
    if let Some(s) = &file {
        rows.extend(run_scenario("file", s, false, &campaign)?);
    }
    write(&out, &rows, &profile)?;
    let c = counts(&rows);
    println!("{}", markdown(&rows));
    println!(
        "{} ({:.0} s); wrote {}/faults.md and faults.json",
        summary_line(&rows),
        started.elapsed().as_secs_f64(),
        out.display()
    );
    Ok(if c.fail > 0 {
        std::process::ExitCode::from(1)
    } else if c.inconclusive + c.skipped > 0 {
        std::process::ExitCode::from(EXIT_INCONCLUSIVE)
    } else {
        std::process::ExitCode::SUCCESS
    })
}
