//! The preflight report: what kernel this is, what real-time means it grants, and where
//! interrupts land, with loud warnings for everything missing.
//!
//! [`RtSetup::apply`] performs the setup of a real-time thread (pin, lock, FIFO, DMA latency)
//! and returns the report; [`Preflight::inspect`] reads the system state only. Parsers are
//! pure functions so they are tested on captured text. This module must not abort: whether a
//! missing grant is fatal is the process's decision.

use crate::sched::{self, CpuDmaLatency};
use serde::Serialize;

/// Preemption model of the running kernel.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PreemptModel {
    /// PREEMPT_RT (fully preemptible, threaded interrupts).
    PreemptRt,
    /// PREEMPT_DYNAMIC, with the current mode when readable (none, voluntary, full, lazy).
    PreemptDynamic { mode: Option<String> },
    /// CONFIG_PREEMPT (low-latency desktop).
    Preempt,
    /// CONFIG_PREEMPT_VOLUNTARY or CONFIG_PREEMPT_NONE.
    None,
}

impl PreemptModel {
    pub fn name(&self) -> String {
        match self {
            PreemptModel::PreemptRt => "PREEMPT_RT".into(),
            PreemptModel::PreemptDynamic { mode: Some(m) } => format!("PREEMPT_DYNAMIC ({m})"),
            PreemptModel::PreemptDynamic { mode: None } => "PREEMPT_DYNAMIC".into(),
            PreemptModel::Preempt => "PREEMPT".into(),
            PreemptModel::None => "NONE".into(),
        }
    }
}

/// Decides the model from `/sys/kernel/realtime`, `/sys/kernel/debug/sched/preempt` (e.g.
/// `none voluntary (full) lazy`, the current mode in parentheses) and `uname -v`.
pub fn parse_preempt(
    realtime: Option<&str>,
    debug_preempt: Option<&str>,
    uname_v: &str,
) -> PreemptModel {
    if realtime.map(str::trim) == Some("1") || uname_v.contains("PREEMPT_RT") {
        return PreemptModel::PreemptRt;
    }
    let mode = debug_preempt.and_then(|s| {
        let start = s.find('(')?;
        let end = s[start..].find(')')? + start;
        Some(s[start + 1..end].to_string())
    });
    if uname_v.contains("PREEMPT_DYNAMIC") || mode.is_some() {
        PreemptModel::PreemptDynamic { mode }
    } else if uname_v.split_whitespace().any(|w| w == "PREEMPT") {
        PreemptModel::Preempt
    } else {
        PreemptModel::None
    }
}

/// Parses a kernel CPU list such as `0-2,5` (empty for an empty file).
pub fn parse_cpu_list(s: &str) -> Vec<usize> {
    let mut cpus = Vec::new();
    for part in s.trim().split(',').filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((a, b)) => {
                if let (Ok(a), Ok(b)) = (a.trim().parse::<usize>(), b.trim().parse::<usize>()) {
                    cpus.extend(a..=b);
                }
            }
            None => {
                if let Ok(c) = part.trim().parse() {
                    cpus.push(c);
                }
            }
        }
    }
    cpus
}

/// One line of /proc/interrupts.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct IrqLine {
    /// IRQ number or name (`24`, `LOC`, `RES`).
    pub irq: String,
    /// Device or description (the rest of the line).
    pub name: String,
    /// Count per CPU column.
    pub per_cpu: Vec<u64>,
}

impl IrqLine {
    pub fn total(&self) -> u64 {
        self.per_cpu.iter().sum()
    }

    /// A numbered (device) interrupt, as opposed to LOC, RES, CAL and friends.
    pub fn is_device(&self) -> bool {
        self.irq.chars().all(|c| c.is_ascii_digit())
    }
}

/// Where interrupts land: device interrupts per CPU, and the busiest lines.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Default)]
pub struct IrqSummary {
    /// Sum of device (numbered) interrupts per CPU column.
    pub device_per_cpu: Vec<u64>,
    /// The busiest lines (device or not), most counts first.
    pub top: Vec<IrqLine>,
}

/// Parses /proc/interrupts text; keeps the `top_n` busiest lines.
pub fn parse_interrupts(text: &str, top_n: usize) -> IrqSummary {
    let mut lines = text.lines();
    let ncpu = lines
        .next()
        .map(|h| {
            h.split_whitespace()
                .filter(|w| w.starts_with("CPU"))
                .count()
        })
        .unwrap_or(0);
    let mut all = Vec::new();
    for line in lines {
        let Some((irq, rest)) = line.split_once(':') else {
            continue;
        };
        let mut words = rest.split_whitespace().peekable();
        let mut per_cpu = Vec::with_capacity(ncpu);
        while per_cpu.len() < ncpu {
            match words.peek().and_then(|w| w.parse::<u64>().ok()) {
                Some(v) => {
                    per_cpu.push(v);
                    words.next();
                }
                None => break,
            }
        }
        if per_cpu.is_empty() {
            continue; // ERR:, MIS: with a single total
        }
        per_cpu.resize(ncpu, 0);
        let name = words.collect::<Vec<_>>().join(" ");
        all.push(IrqLine {
            irq: irq.trim().to_string(),
            name,
            per_cpu,
        });
    }
    let mut device_per_cpu = vec![0u64; ncpu];
    for l in all.iter().filter(|l| l.is_device()) {
        for (d, c) in device_per_cpu.iter_mut().zip(&l.per_cpu) {
            *d += c;
        }
    }
    all.sort_by_key(|l| std::cmp::Reverse(l.total()));
    all.truncate(top_n);
    IrqSummary {
        device_per_cpu,
        top: all,
    }
}

/// What the machine is and what the process was granted.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Preflight {
    /// `uname -r`.
    pub kernel_release: String,
    /// `uname -v` (build string; names the preemption model).
    pub kernel_version: String,
    pub preempt_model: PreemptModel,
    /// SCHED_FIFO was set on the real-time thread.
    pub fifo_granted: bool,
    /// mlockall succeeded.
    pub mlock_granted: bool,
    /// /dev/cpu_dma_latency is held open with a request.
    pub dma_latency_granted: bool,
    /// CPU the real-time thread is pinned to (None: not pinned).
    pub cpu: Option<usize>,
    /// CPUs isolated from the scheduler (`/sys/devices/system/cpu/isolated`).
    pub isolated_cpus: Vec<usize>,
    /// `/proc/sys/kernel/sched_rt_runtime_us` (-1: RT throttling off).
    pub rt_runtime_us: Option<i64>,
    /// `/proc/sys/kernel/sched_rt_period_us`.
    pub rt_period_us: Option<i64>,
    pub irq: IrqSummary,
    /// One line per problem found; empty on a fully real-time setup.
    pub warnings: Vec<String>,
}

fn read_trimmed(path: &str) -> Option<String> {
    std::fs::read_to_string(path)
        .ok()
        .map(|s| s.trim().to_string())
}

fn uname() -> (String, String) {
    // SAFETY: utsname is plain data; uname fills it with NUL-terminated strings.
    unsafe {
        let mut u: libc::utsname = std::mem::zeroed();
        if libc::uname(&mut u) != 0 {
            return (String::new(), String::new());
        }
        let s = |f: &[libc::c_char]| {
            std::ffi::CStr::from_ptr(f.as_ptr())
                .to_string_lossy()
                .into_owned()
        };
        (s(&u.release), s(&u.version))
    }
}

impl Preflight {
    /// Busiest interrupt lines kept in the report.
    pub const IRQ_TOP: usize = 8;

    /// Reads the system state; the grants are what the caller obtained.
    pub fn inspect(
        fifo_granted: bool,
        mlock_granted: bool,
        dma_latency_granted: bool,
        cpu: Option<usize>,
    ) -> Self {
        let (kernel_release, kernel_version) = uname();
        let preempt_model = parse_preempt(
            read_trimmed("/sys/kernel/realtime").as_deref(),
            read_trimmed("/sys/kernel/debug/sched/preempt").as_deref(),
            &kernel_version,
        );
        let isolated_cpus = read_trimmed("/sys/devices/system/cpu/isolated")
            .map(|s| parse_cpu_list(&s))
            .unwrap_or_default();
        let num = |p: &str| read_trimmed(p).and_then(|s| s.parse::<i64>().ok());
        let irq = std::fs::read_to_string("/proc/interrupts")
            .map(|t| parse_interrupts(&t, Self::IRQ_TOP))
            .unwrap_or_default();
        let mut p = Self {
            kernel_release,
            kernel_version,
            preempt_model,
            fifo_granted,
            mlock_granted,
            dma_latency_granted,
            cpu,
            isolated_cpus,
            rt_runtime_us: num("/proc/sys/kernel/sched_rt_runtime_us"),
            rt_period_us: num("/proc/sys/kernel/sched_rt_period_us"),
            irq,
            warnings: Vec::new(),
        };
        p.warnings = p.derive_warnings();
        p
    }

    fn derive_warnings(&self) -> Vec<String> {
        let mut w = Vec::new();
        if self.preempt_model != PreemptModel::PreemptRt {
            w.push(format!(
                "kernel is {} not PREEMPT_RT: latency tails are not bounded",
                self.preempt_model.name()
            ));
        }
        if !self.fifo_granted {
            w.push("SCHED_FIFO not granted: the control loop runs at normal priority".into());
        }
        if !self.mlock_granted {
            w.push("mlockall not granted: page faults can stall the loop".into());
        }
        if !self.dma_latency_granted {
            w.push("/dev/cpu_dma_latency not held: deep C-states can add wake-up latency".into());
        }
        match self.cpu {
            None => w.push("real-time thread not pinned to a CPU".into()),
            Some(c) if !self.isolated_cpus.contains(&c) => w.push(format!(
                "CPU {c} is not isolated (isolated: {:?}): other tasks share it",
                self.isolated_cpus
            )),
            Some(_) => {}
        }
        if let Some(c) = self.cpu {
            let total: u64 = self.irq.device_per_cpu.iter().sum();
            let here = self.irq.device_per_cpu.get(c).copied().unwrap_or(0);
            if total > 0 && here > 0 {
                w.push(format!(
                    "device interrupts land on CPU {c}: {here} of {total} ({:.1} %)",
                    100.0 * here as f64 / total as f64
                ));
            }
        }
        if let (Some(rt), Some(period)) = (self.rt_runtime_us, self.rt_period_us) {
            if rt >= 0 {
                w.push(format!(
                    "RT throttling on: SCHED_FIFO tasks get at most {rt} us per {period} us"
                ));
            }
        }
        w
    }

    /// Real-time kernel, FIFO and locked memory all granted.
    pub fn is_realtime(&self) -> bool {
        self.preempt_model == PreemptModel::PreemptRt && self.fifo_granted && self.mlock_granted
    }

    /// A human-readable block; every warning on its own `WARNING:` line.
    pub fn render(&self) -> String {
        let yes = |b: bool| if b { "granted" } else { "NOT granted" };
        let mut s = String::new();
        s.push_str(&format!(
            "preflight: kernel {} [{}]\n",
            self.kernel_release, self.kernel_version
        ));
        s.push_str(&format!("  preemption     {}\n", self.preempt_model.name()));
        s.push_str(&format!("  SCHED_FIFO     {}\n", yes(self.fifo_granted)));
        s.push_str(&format!("  mlockall       {}\n", yes(self.mlock_granted)));
        s.push_str(&format!(
            "  cpu_dma_lat.   {}\n",
            yes(self.dma_latency_granted)
        ));
        s.push_str(&format!(
            "  cpu            {}\n",
            self.cpu.map_or("not pinned".into(), |c| c.to_string())
        ));
        s.push_str(&format!("  isolated cpus  {:?}\n", self.isolated_cpus));
        s.push_str(&format!(
            "  rt throttling  runtime {} us / period {} us\n",
            self.rt_runtime_us.map_or("?".into(), |v| v.to_string()),
            self.rt_period_us.map_or("?".into(), |v| v.to_string())
        ));
        s.push_str(&format!(
            "  device irqs per cpu {:?}\n",
            self.irq.device_per_cpu
        ));
        for l in self.irq.top.iter().take(4) {
            s.push_str(&format!(
                "    irq {:>5} {:?} {}\n",
                l.irq, l.per_cpu, l.name
            ));
        }
        s.push_str(&format!(
            "  real-time      {}\n",
            if self.is_realtime() { "yes" } else { "NO" }
        ));
        for w in &self.warnings {
            s.push_str(&format!("WARNING: {w}\n"));
        }
        s
    }
}

/// What a real-time thread asks for; [`RtSetup::apply`] runs on that thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RtSetup {
    /// CPU to pin to.
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority (1..=99).
    pub fifo_priority: Option<i32>,
    /// mlockall(MCL_CURRENT | MCL_FUTURE).
    pub lock_memory: bool,
    /// Hold /dev/cpu_dma_latency at 0.
    pub dma_latency: bool,
    /// Stack bytes to prefault (after locking).
    pub prefault_stack_bytes: usize,
}

impl Default for RtSetup {
    fn default() -> Self {
        Self {
            cpu: None,
            fifo_priority: Some(80),
            lock_memory: true,
            dma_latency: true,
            prefault_stack_bytes: 512 * 1024,
        }
    }
}

/// The result of [`RtSetup::apply`]: keep `dma_guard` alive as long as the loop runs.
#[derive(Debug)]
pub struct RtApplied {
    pub preflight: Preflight,
    pub dma_guard: Option<CpuDmaLatency>,
}

impl RtSetup {
    /// Tries each requested measure on the calling thread, in the order pin, lock, prefault,
    /// DMA latency, FIFO (last, so the setup itself runs at normal priority). Failures become
    /// warnings carrying the OS error; nothing panics.
    pub fn apply(&self) -> RtApplied {
        let mut errors = Vec::new();
        let mut cpu = None;
        if let Some(c) = self.cpu {
            match sched::pin_to_cpu(c) {
                Ok(()) => cpu = Some(c),
                Err(e) => errors.push(e.to_string()),
            }
        }
        let mlock = self.lock_memory && record(sched::lock_memory(), &mut errors);
        sched::prefault_stack(self.prefault_stack_bytes);
        let dma_guard = if self.dma_latency {
            match CpuDmaLatency::request(0) {
                Ok(g) => Some(g),
                Err(e) => {
                    errors.push(e.to_string());
                    None
                }
            }
        } else {
            None
        };
        let fifo = match self.fifo_priority {
            Some(p) => record(sched::set_fifo(p), &mut errors),
            None => false,
        };
        let mut preflight = Preflight::inspect(fifo, mlock, dma_guard.is_some(), cpu);
        preflight.warnings.extend(errors);
        RtApplied {
            preflight,
            dma_guard,
        }
    }
}

fn record(r: Result<(), sched::RtError>, errors: &mut Vec<String>) -> bool {
    match r {
        Ok(()) => true,
        Err(e) => {
            errors.push(e.to_string());
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn preempt_models() {
        assert_eq!(
            parse_preempt(Some("1"), None, "#1 SMP"),
            PreemptModel::PreemptRt
        );
        assert_eq!(
            parse_preempt(None, None, "#1 SMP PREEMPT_RT Tue"),
            PreemptModel::PreemptRt
        );
        assert_eq!(
            parse_preempt(
                None,
                Some("none voluntary (full) lazy"),
                "#1 SMP PREEMPT_DYNAMIC"
            ),
            PreemptModel::PreemptDynamic {
                mode: Some("full".into())
            }
        );
        assert_eq!(
            parse_preempt(None, None, "#1 SMP PREEMPT_DYNAMIC @0"),
            PreemptModel::PreemptDynamic { mode: None }
        );
        assert_eq!(
            parse_preempt(Some("0"), None, "#1 SMP PREEMPT Mon"),
            PreemptModel::Preempt
        );
        assert_eq!(parse_preempt(None, None, "#1 SMP Mon"), PreemptModel::None);
    }

    #[test]
    fn cpu_lists() {
        assert_eq!(parse_cpu_list(""), Vec::<usize>::new());
        assert_eq!(parse_cpu_list("3\n"), vec![3]);
        assert_eq!(parse_cpu_list("0-2,5,7-8"), vec![0, 1, 2, 5, 7, 8]);
    }

    const INTERRUPTS: &str = "           CPU0       CPU1
  0:         40          0   IO-APIC   2-edge      timer
 24:       1000         10   PCI-MSI 49152-edge      virtio0-config
 25:          5       9000   PCI-MSI 49153-edge      virtio0-input.0
LOC:     500000     400000   Local timer interrupts
ERR:          0
";

    #[test]
    fn interrupts_summary() {
        let s = parse_interrupts(INTERRUPTS, 2);
        assert_eq!(s.device_per_cpu, vec![1045, 9010]);
        assert_eq!(s.top.len(), 2);
        assert_eq!(s.top[0].irq, "LOC");
        assert_eq!(s.top[0].per_cpu, vec![500000, 400000]);
        assert_eq!(s.top[1].irq, "25");
        assert_eq!(s.top[1].name, "PCI-MSI 49153-edge virtio0-input.0");
    }

    #[test]
    fn warnings_name_what_is_missing() {
        let mut p = Preflight::inspect(false, false, false, Some(1));
        p.irq = parse_interrupts(INTERRUPTS, 4);
        p.isolated_cpus = vec![];
        p.rt_runtime_us = Some(950_000);
        p.rt_period_us = Some(1_000_000);
        p.preempt_model = PreemptModel::PreemptDynamic { mode: None };
        p.warnings = p.derive_warnings();
        let text = p.render();
        for needle in [
            "not PREEMPT_RT",
            "SCHED_FIFO not granted",
            "mlockall not granted",
            "cpu_dma_latency not held",
            "CPU 1 is not isolated",
            "device interrupts land on CPU 1: 9010 of 10055",
            "RT throttling on",
        ] {
            assert!(text.contains(needle), "missing {needle:?} in\n{text}");
        }
        assert_eq!(text.matches("WARNING: ").count(), p.warnings.len());
        assert!(!p.is_realtime());

        p.preempt_model = PreemptModel::PreemptRt;
        p.fifo_granted = true;
        p.mlock_granted = true;
        p.dma_latency_granted = true;
        p.isolated_cpus = vec![1];
        p.irq.device_per_cpu = vec![5, 0];
        p.rt_runtime_us = Some(-1);
        p.warnings = p.derive_warnings();
        assert!(p.is_realtime());
        assert!(p.warnings.is_empty(), "{:?}", p.warnings);
    }

    #[test]
    fn apply_reports_exactly_what_it_got() {
        std::thread::spawn(|| {
            let setup = RtSetup {
                cpu: Some(0),
                fifo_priority: Some(1),
                lock_memory: false,
                dma_latency: true,
                prefault_stack_bytes: 64 * 1024,
            };
            let applied = setup.apply();
            let p = &applied.preflight;
            assert_eq!(p.fifo_granted, sched::is_fifo());
            assert_eq!(p.dma_latency_granted, applied.dma_guard.is_some());
            assert!(!p.mlock_granted, "not requested");
            assert_eq!(p.cpu, Some(0));
            assert!(p.render().contains("mlockall       NOT granted"));
            let _ = sched::set_normal();
        })
        .join()
        .unwrap();
    }

    #[test]
    fn inspect_reads_this_machine() {
        let p = Preflight::inspect(false, false, false, None);
        assert!(!p.kernel_release.is_empty());
        assert!(p.warnings.iter().any(|w| w.contains("not pinned")));
    }
}
