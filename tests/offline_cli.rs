//! `flexaxis sim`, run in-process through `flexaxis::cli::run` as the binary runs it: what it
//! writes, and what it refuses before anything runs.

use clap::Parser;
use flexaxis::cli::{run, Cli};
use flexaxis::sim::TRACE_HEADER;
use std::path::{Path, PathBuf};

/// A folder under the system temp dir, unique to this process and test, removed on drop (even
/// when the test fails).
struct TempDir(PathBuf);

impl TempDir {
    fn new(test: &str) -> Self {
        let dir = std::env::temp_dir().join(format!(
            "flexaxis-offline-cli-{}-{test}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("create temp dir");
        Self(dir)
    }

    fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// `flexaxis ARGS..`: Ok on success, the user's error text (`{:#}`, as `main` prints it) on failure.
fn flexaxis(args: &[&str]) -> Result<(), String> {
    let cli = Cli::try_parse_from(std::iter::once("flexaxis").chain(args.iter().copied()))
        .map_err(|e| e.to_string())?;
    run(cli).map(|_| ()).map_err(|e| format!("{e:#}"))
}

/// Every key of NOTES.md's "Metrics of a move" table, X expanded to 0.05, 0.2, 0.5, 1.
fn notes_metric_keys() -> Vec<String> {
    let mut keys: Vec<String> = ["t_ref_end", "m_t95", "l_t95"].map(String::from).to_vec();
    for family in ["m_reach", "l_reach", "m_settle", "l_settle"] {
        for x in ["0.05", "0.2", "0.5", "1"] {
            keys.push(format!("{family}_{x}"));
        }
    }
    for k in [
        "m_overshoot",
        "l_overshoot",
        "res_pp",
        "res_pp_1s",
        "res_amp",
        "e1_max",
        "e1_rms",
        "e2_max",
        "e2_rms",
        "u_max",
        "a1ref_max",
    ] {
        keys.push(k.into());
    }
    keys
}

const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];

fn check_trace(path: &Path, rows: usize, duration: f64) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some(TRACE_HEADER));
    let body: Vec<&str> = lines.collect();
    assert_eq!(body.len(), rows, "{}", path.display());
    for line in [body[0], body[rows - 1]] {
        let fields: Vec<f64> = line.split(',').map(|f| f.parse().unwrap()).collect();
        assert_eq!(fields.len(), TRACE_HEADER.split(',').count());
    }
    let t_last: f64 = body[rows - 1].split(',').next().unwrap().parse().unwrap();
    assert!((t_last - duration).abs() < 1e-9, "last t = {t_last}");
}

#[test]
fn sim_writes_trace_metrics_and_figures() {
    let tmp = TempDir::new("sim");
    let out = tmp.path("run");
    flexaxis(&["sim", "--out", out.to_str().unwrap()]).unwrap();

    // Default record: 4.5 s at 1 kHz, samples t_0 .. t_4500.
    check_trace(&out.join("trace.csv"), 4501, 4.5);
    check_trace(&out.join("trace_industrial.csv"), 4501, 4.5);

    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    let obj = metrics.as_object().expect("metrics.json is an object");
    for key in notes_metric_keys() {
        let v = obj
            .get(&key)
            .unwrap_or_else(|| panic!("metrics.json lacks `{key}`"));
        assert!(v.is_number() || v.is_null(), "`{key}` = {v}");
    }
    assert_eq!(obj["params"]["law"], "accfb");
    assert_eq!(obj["params"]["jerk"], 500.0);
    let u_max = obj["u_max"].as_f64().unwrap();
    assert!(u_max > 0.0 && u_max <= 10_000.0, "u_max = {u_max}");
    assert_eq!(obj["compare"]["params"]["law"], "industrial");

    for png in ["positions.png", "zoom.png", "force.png"] {
        let bytes = std::fs::read(out.join(png)).unwrap_or_else(|e| panic!("{png}: {e}"));
        assert!(bytes.len() > 1000, "{png}: only {} bytes", bytes.len());
        assert_eq!(bytes[..8], PNG_SIGNATURE, "{png} is not a PNG");
    }
}

#[test]
fn sim_duration_sets_the_row_count() {
    let tmp = TempDir::new("duration");
    let out = tmp.path("run");
    flexaxis(&[
        "sim",
        "--no-compare",
        "--duration",
        "1.25",
        "--out",
        out.to_str().unwrap(),
    ])
    .unwrap();
    check_trace(&out.join("trace.csv"), 1251, 1.25);
    assert!(!out.join("trace_industrial.csv").exists());
}

/// Writes `toml_text` as a config, runs `sim` with it and returns the error text; asserts that
/// the output folder was not created.
fn refused_config(tmp: &TempDir, name: &str, toml_text: &str) -> String {
    let config = tmp.path(&format!("{name}.toml"));
    std::fs::write(&config, toml_text).unwrap();
    let out = tmp.path(&format!("out-{name}"));
    let err = flexaxis(&[
        "sim",
        "--config",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ])
    .expect_err(&format!("{name}: {toml_text:?} was accepted"));
    assert!(
        !out.exists(),
        "{name}: output folder created before refusal"
    );
    err
}

#[test]
fn bad_configurations_are_refused_naming_key_and_value() {
    let tmp = TempDir::new("config");
    // (name, file, text that must appear in the message: key, value)
    let cases: [(&str, &str, &[&str]); 6] = [
        ("m1", "[plant]\nm1 = -1.0\n", &["plant.m1", "-1"]),
        ("m2", "[plant]\nm2 = nan\n", &["plant.m2", "NaN"]),
        // k(1 m) = 1.27e5 - 3e5 * 0.444 = -6.2e3 N/m: the stiffness reaches zero in the stroke.
        (
            "stiffness",
            "[plant]\nstiffness_slope = -3.0e5\n",
            &["plant.stiffness_slope", "-300000", "k(x2) > 0"],
        ),
        (
            "target",
            "[move]\ntarget = 1.5\n",
            &["move.target", "1.5", "stroke"],
        ),
        ("jerk", "[move]\nj_max = 0.0\n", &["move.j_max", "= 0"]),
        ("unknown", "[plant]\nmass1 = 350.0\n", &["mass1"]),
    ];
    for (name, text, needles) in cases {
        let err = refused_config(&tmp, name, text);
        eprintln!("{name}: {err}");
        for needle in needles {
            assert!(err.contains(needle), "{name}: `{needle}` not in: {err}");
        }
    }
}

#[test]
fn zero_jerk_on_the_command_line_is_refused_naming_the_key() {
    let tmp = TempDir::new("jerk");
    let out = tmp.path("out");
    let err = flexaxis(&["sim", "--jerk", "0", "--out", out.to_str().unwrap()]).unwrap_err();
    assert!(err.contains("move.j_max") && err.contains("= 0"), "{err}");
    assert!(!out.exists());
}

#[test]
fn plain_scurve_load_move_is_refused_by_the_force_limit() {
    let tmp = TempDir::new("force");
    let out = tmp.path("out");
    let err = flexaxis(&[
        "sim",
        "--mode",
        "load",
        "--profile",
        "scurve",
        "--jerk",
        "500",
        "--out",
        out.to_str().unwrap(),
    ])
    .unwrap_err();
    eprintln!("{err}");
    assert!(!out.exists(), "output folder created for a refused move");
    // "... needs a peak force of P N at t = .. s, beyond the drive limit of 10000 N ..."
    let peak: f64 = err
        .split("peak force of ")
        .nth(1)
        .and_then(|rest| rest.split(" N").next())
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("no peak force in N in: {err}"));
    assert!(err.contains("drive limit of 10000 N"), "{err}");
    // NOTES.md: tens of kN at J = 500.
    assert!(peak > 10_000.0, "peak {peak} N not beyond the limit");
}

#[test]
fn timing_profile_is_one_of_three_names_for_run_and_faults() {
    for cmd in ["run", "faults"] {
        let err = flexaxis(&[cmd, "--timing", "sometimes"]).unwrap_err();
        assert!(err.contains("--timing"), "{cmd}: {err}");
        for name in ["auto", "strict", "tolerant"] {
            assert!(err.contains(name), "{cmd}: {err}");
            Cli::try_parse_from(["flexaxis", cmd, "--timing", name])
                .unwrap_or_else(|e| panic!("{cmd} --timing {name}: {e}"));
        }
    }
}

/// Bad input to `run` and `margin` is refused before anything starts, naming what and why.
#[test]
fn bad_run_and_margin_input_is_refused_naming_it() {
    let tmp = TempDir::new("bad-input");
    // Zero work cycles, on the command line and in the launch file.
    let e = flexaxis(&["run", "--cycles", "0"]).unwrap_err();
    assert!(e.contains("--cycles") && e.contains('0'), "{e}");
    let launch = tmp.path("zero.toml");
    std::fs::write(&launch, "[runtime]\ncycles = 0\n").unwrap();
    let e = flexaxis(&["run", launch.to_str().unwrap()]).unwrap_err();
    assert!(e.contains("runtime.cycles"), "{e}");
    // A drive watchdog beyond a second is no watchdog.
    std::fs::write(&launch, "[runtime]\nwatchdog_ms = 5000.0\n").unwrap();
    let e = flexaxis(&["run", launch.to_str().unwrap()]).unwrap_err();
    assert!(
        e.contains("runtime.watchdog_ms") && e.contains("5000"),
        "{e}"
    );
    // A budget override above the law's margin / safety factor names the key and the margin.
    std::fs::write(&launch, "[budget]\nindustrial_max_us = 50000.0\n").unwrap();
    let e = flexaxis(&[
        "run",
        launch.to_str().unwrap(),
        "--out",
        tmp.path("never").to_str().unwrap(),
    ])
    .unwrap_err();
    assert!(
        e.contains("budget.industrial_max_us") && e.contains("margin"),
        "{e}"
    );
    assert!(!tmp.path("never").exists(), "nothing was created");
    // A run folder that holds anything is refused, named.
    let used = tmp.path("used");
    std::fs::create_dir_all(&used).unwrap();
    std::fs::write(used.join("faults.toml"), "# an earlier run's\n").unwrap();
    let e = flexaxis(&["run", "--out", used.to_str().unwrap()]).unwrap_err();
    assert!(
        e.contains("not empty") && e.contains(used.to_str().unwrap()),
        "{e}"
    );
    // margin's search range and stroke points are bounded.
    for (flag, v) in [
        ("--max-latency-us", "0"),
        ("--max-latency-us", "2e6"),
        ("--max-latency-us", "NaN"),
        ("--stroke-points", "0"),
        ("--stroke-points", "5000"),
    ] {
        let e = flexaxis(&["margin", flag, v]).unwrap_err();
        assert!(e.contains(flag), "{flag} {v}: {e}");
    }
}

const ROBOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../launch/robot.toml");

/// A machine file: one trace with the first axis's columns then `<name>.<column>`, metrics
/// with the first axis at the top level and every axis under `axes`, figures per axis and the
/// path's.
#[test]
fn sim_of_a_machine_file_writes_every_axis() {
    let tmp = TempDir::new("machine");
    let out = tmp.path("run");
    flexaxis(&["sim", "--config", ROBOT, "--out", out.to_str().unwrap()]).unwrap();
    let text = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let header = text.lines().next().unwrap();
    assert!(
        header.starts_with(&format!("{TRACE_HEADER},y.x1,y.v1,")),
        "{header}"
    );
    assert!(header.ends_with(",z.a1_ref,z.x2_ref"), "{header}");
    let columns = header.split(',').count();
    assert_eq!(columns, 12 + 2 * 11);
    assert_eq!(text.lines().count(), 4502);
    let last: Vec<f64> = text
        .lines()
        .last()
        .unwrap()
        .split(',')
        .map(|f| f.parse().unwrap())
        .collect();
    assert_eq!(last.len(), columns);
    assert!(
        (last[1] - 0.9).abs() < 1e-3 && (last[12] - 0.4).abs() < 1e-3,
        "{last:?}"
    );

    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    for key in notes_metric_keys() {
        assert!(m.get(&key).is_some(), "top-level `{key}` (the first axis)");
        for axis in ["x", "y", "z"] {
            assert!(m["axes"][axis].get(&key).is_some(), "axes.{axis}.{key}");
        }
    }
    assert_eq!(m["m_t95"], m["axes"]["x"]["m_t95"]);
    let motors = m["path_error"]["motor_max"].as_f64().unwrap();
    assert!(
        motors > 0.0 && motors < 0.5e-3,
        "motors {motors} m from the line"
    );
    assert!(
        out.join("trace_industrial.csv").exists(),
        "the other law on X"
    );
    for png in ["path.png", "x_positions.png", "y_zoom.png", "z_force.png"] {
        let bytes = std::fs::read(out.join(png)).unwrap_or_else(|e| panic!("{png}: {e}"));
        assert_eq!(bytes[..8], PNG_SIGNATURE, "{png} is not a PNG");
    }
}

/// A bad machine file is refused naming the axis and the key, by `sim` and by `run` before
/// anything starts; `soak` (one axis so far) refuses a good one, naming its axes.
#[test]
fn a_bad_machine_file_is_refused_naming_axis_and_key() {
    let tmp = TempDir::new("bad-machine");
    let file = tmp.path("bad.toml");
    let text = std::fs::read_to_string(ROBOT)
        .unwrap()
        .replacen("mass = 30.0", "mass = -30.0", 1);
    std::fs::write(&file, text).unwrap();
    let out = tmp.path("run");
    let e = flexaxis(&[
        "sim",
        "--config",
        file.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ])
    .unwrap_err();
    assert!(
        e.contains("[[axis]] `z`: invalid `plant.mass` = -30"),
        "{e}"
    );
    assert!(!out.exists(), "nothing written");
    let run_out = tmp.path("run-refused");
    let e = flexaxis(&[
        "run",
        file.to_str().unwrap(),
        "--out",
        run_out.to_str().unwrap(),
    ])
    .unwrap_err();
    assert!(
        e.contains("[[axis]] `z`: invalid `plant.mass` = -30"),
        "{e}"
    );
    assert!(!run_out.exists(), "nothing written");
    let e = flexaxis(&["soak", ROBOT, "--duration", "1s"]).unwrap_err();
    assert!(
        e.contains("runs one axis so far") && e.contains("3 axes"),
        "{e}"
    );
}

/// `sim --table` on a machine file runs the paper's matrix on its flexible axis, with the path
/// error of every row.
#[test]
fn sim_table_of_a_machine_file() {
    let tmp = TempDir::new("machine-table");
    let out = tmp.path("table");
    flexaxis(&[
        "sim",
        "--table",
        "--config",
        ROBOT,
        "--out",
        out.to_str().unwrap(),
    ])
    .unwrap();
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("table.json")).unwrap()).unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 40);
    let accfb_load = rows
        .iter()
        .find(|r| {
            r["group"] == "matrix"
                && r["law"] == "accfb"
                && r["mode"] == "load"
                && r["jerk"] == 50.0
        })
        .unwrap();
    // The paper: with acceleration feedback and a fitting jerk the load oscillation stays
    // under 0.2 mm; on the machine too, and the loads stay on the line.
    let res_amp = accfb_load["metrics"]["res_amp"].as_f64().unwrap();
    assert!(res_amp < 0.2e-3, "res_amp {res_amp} m");
    assert!(accfb_load["path_error"]["load_max"].as_f64().unwrap() < 0.5e-3);
    assert!(accfb_load["metrics"]["axes"]["y"].is_object());
    let md = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(md.contains("Machine of 3 axes (x, y, z)"), "{md}");
    assert!(md.contains("path error motors / loads [mm]"));
}
