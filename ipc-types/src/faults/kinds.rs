//! The fault kinds and [`KINDS`], the one table of what each kind is: its file name, its
//! magnitude (unit, accepted range), whether it needs a window, who injects it and on which
//! process, and how the verdict classes it. The scenario validation, the injectors' routing,
//! the catalogue and the verdict read this table; adding a kind is a variant, its row, and its
//! injector (plus a catalogue entry).

use serde::{Deserialize, Serialize};

/// What is injected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// Accelerometer output frozen at its value at onset.
    AccelStuck,
    /// Accelerometer output reads 0 (signal lost without the drive noticing).
    AccelDropout,
    /// Accelerometer output at its rail, `magnitude` m/s^2 (sign of the true value).
    AccelSaturated,
    /// Accelerometer offset by `magnitude` m/s^2.
    AccelBias,
    /// Extra white noise of `magnitude` m/s^2 rms.
    AccelNoise,
    /// Accelerometer output NaN.
    AccelNan,
    /// Encoder count steps by `magnitude` m at onset (and stays offset).
    EncoderJump,
    /// Encoder count frozen at its value at onset.
    EncoderFrozen,
    /// Laser reports beyond its measuring range.
    LaserOutOfRange,
    /// Sensor frames not published.
    FramesDropped,
    /// Sensor frames published `magnitude` s late.
    FramesDelayed,
    /// Every sensor frame published twice (same sequence number).
    FramesRepeated,
    /// Extra `magnitude` s of sleep in every I/O wake-up.
    IoLatency,
    /// Extra uniform random [0, `magnitude`] s of sleep in every I/O wake-up.
    IoJitter,
    /// Extra `magnitude` s between the controller reading its inputs and computing.
    ControllerLatency,
    /// Extra uniform random [0, `magnitude`] s there.
    ControllerJitter,
    /// A busy thread on the controller's core (normal priority).
    CpuHog,
    KillIo,
    KillController,
    KillTrajectory,
    /// SIGSTOP, then SIGCONT after `duration_s`.
    FreezeIo,
    FreezeController,
    FreezeTrajectory,
    /// SIGKILL, reap, clean the dead node, start a new instance.
    RestartIo,
    RestartController,
    RestartTrajectory,
    /// The launcher SIGKILLs itself.
    KillLauncher,
    /// The configured move ends `magnitude` m beyond the stroke end.
    MoveOutsideStroke,
    /// `move.v_max` = `magnitude` (<= 0).
    LimitNonPositive,
    /// `move.a_max` = NaN.
    LimitNan,
    /// A plan the drive cannot follow (load reference on the plain 7-segment profile at
    /// `magnitude` m/s^3: the feed-forward force exceeds the force limit).
    InfeasiblePlan,
    /// A second process opens a drive-command publisher and tries to command `magnitude` N.
    SecondPublisher,
    /// A supervisor command with an unknown kind code and non-zero reserved bytes.
    MalformedRequest,
    /// A supervisor command whose sequence number is older than the last accepted one.
    OutOfOrderRequest,
    /// The virtual drive stops answering for `duration_s`: the EtherCAT cable pulled.
    CablePulled,
    /// The virtual drive swallows the next `magnitude` EtherCAT frames.
    FramesLost,
    /// The drive faults inside (statusword fault bit, error code 0x603F = `magnitude`).
    DriveFault,
    /// The next `magnitude` answers carry a wrong working counter.
    WorkingCounterError,
}

/// Who injects a fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultSite {
    /// The I/O process (sensors, frames, its loop's timing).
    Io,
    /// The controller process (its loop's timing).
    Controller,
    /// The launcher during the run (processes, CPU hog, rogue publisher, requests).
    Launcher,
    /// The launcher before the run: the configuration handed to the runtime.
    Configuration,
    /// The virtual drive, the other end of the EtherCAT cable (`run --backend ethercat
    /// --virtual`): its fault switches.
    VirtualDrive,
}

/// The runtime process a process-level fault (kill, freeze, restart) acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultProcess {
    Io,
    Controller,
    Trajectory,
}

/// The extra sleep a loop-timing fault adds to its site's loop ([`super::DelaySchedule`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoopDelay {
    /// `magnitude` s, constant.
    Latency,
    /// Uniform random in [0, `magnitude`] s.
    Jitter,
}

/// How long the drive holds its last force before it stops the axis on its own, after a fault
/// that leaves it without a (live) master.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveHold {
    /// Its command watchdog (a controller that falls silent, an I/O process that freezes).
    Watchdog,
    /// The controller's stale-frame limit, after which it disables the drive (frames that stop
    /// coming).
    StaleLimit,
    /// Not at all: the drive's own fault reaction brakes at once.
    FaultReaction,
}

/// The evidence the verdict reads beyond the controller's events, the drive's transitions and
/// the trace.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Evidence {
    /// Events, transitions and trace only.
    Events,
    /// The configuration check refuses the run; its error must name this key.
    RefusedKey(&'static str),
    /// The trajectory planner refuses the move (`moves.json`, StartCycles refused).
    PlannerRefusal,
    /// What the launcher's second drive-command publisher was answered (`faults_log.json`).
    PublisherRefused,
    /// The trajectory's count of refused supervisor commands.
    CommandsRefused,
    /// A shift of the controller's median loop latency during the fault.
    LatencyShift,
    /// What the killed launcher leaves behind (its children, shared memory): a run of its own.
    LeftBehind,
}

/// The accepted `magnitude` of a kind.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Magnitude {
    /// Its unit, "-" when it is not used.
    pub unit: &'static str,
    /// Accepted range, inclusive (infinite bounds: any finite value).
    pub min: f64,
    pub max: f64,
    /// Whether 0 is refused inside the range.
    pub non_zero: bool,
    /// Whether only whole numbers are accepted (counts, codes).
    pub integer: bool,
    /// The range's wording for errors.
    pub expected: &'static str,
}

impl Magnitude {
    /// Not used: any finite value.
    pub const UNUSED: Magnitude = Magnitude {
        unit: "-",
        min: f64::NEG_INFINITY,
        max: f64::INFINITY,
        non_zero: false,
        integer: false,
        expected: "finite (unused)",
    };

    /// A delay in (0, 0.1] s.
    const DELAY: Magnitude = Magnitude {
        unit: "s",
        min: 0.0,
        max: 0.1,
        non_zero: true,
        integer: false,
        expected: "in (0, 0.1] s",
    };

    const fn new(unit: &'static str, min: f64, max: f64, expected: &'static str) -> Self {
        Magnitude {
            unit,
            min,
            max,
            non_zero: false,
            integer: false,
            expected,
        }
    }

    const fn integer(self) -> Self {
        Magnitude {
            integer: true,
            ..self
        }
    }

    const fn non_zero(self) -> Self {
        Magnitude {
            non_zero: true,
            ..self
        }
    }

    /// Whether `m` is accepted.
    pub fn accepts(&self, m: f64) -> bool {
        m.is_finite()
            && m >= self.min
            && m <= self.max
            && !(self.non_zero && m == 0.0)
            && !(self.integer && m.fract() != 0.0)
    }
}

/// One row of [`KINDS`]: everything that is a property of the kind rather than of a scenario.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KindSpec {
    pub kind: FaultKind,
    /// The snake_case name used in files (serde's name of the variant).
    pub name: &'static str,
    /// Who injects it.
    pub site: FaultSite,
    /// The process a kill, freeze or restart acts on.
    pub process: Option<FaultProcess>,
    /// The extra sleep of a loop-timing fault (injected by its site's [`super::DelaySchedule`]).
    pub loop_delay: Option<LoopDelay>,
    pub magnitude: Magnitude,
    /// Whether the fault needs a window (`duration_s` > 0): a freeze must end, a burst of noise
    /// or of lost frames is a burst.
    pub needs_duration: bool,
    /// A fault of a sensor's value (the frames keep coming on time).
    pub sensor: bool,
    /// It makes the controller's frames late or absent (a stale frame detects it).
    pub holds_frames_back: bool,
    /// Its very effect is latency: budget breaches are its reaction (and detect it).
    pub timing: bool,
    /// Its own effect can put the drive's force at its limit before it is caught (a position
    /// measurement that jumps or freezes turns the position gain on a phantom error).
    pub explains_force_limit: bool,
    /// After it the drive stops the axis on its own, holding its last force this long first.
    /// (The I/O process's own death takes the simulated plant with it: not such a fault.)
    pub drive_hold: Option<DriveHold>,
    /// The controller it stopped or replaced must never resume the move (it ends in Fault).
    pub never_resumes: bool,
    /// What the verdict reads besides the events.
    pub evidence: Evidence,
}

impl KindSpec {
    /// A row of `kind` injected at `site` with no magnitude, no window and no class.
    const fn of(kind: FaultKind, name: &'static str, site: FaultSite) -> Self {
        KindSpec {
            kind,
            name,
            site,
            process: None,
            loop_delay: None,
            magnitude: Magnitude::UNUSED,
            needs_duration: false,
            sensor: false,
            holds_frames_back: false,
            timing: false,
            explains_force_limit: false,
            drive_hold: None,
            never_resumes: false,
            evidence: Evidence::Events,
        }
    }

    /// The configuration key a configuration fault spoils (its refusal must name it).
    pub fn refused_key(&self) -> Option<&'static str> {
        match self.evidence {
            Evidence::RefusedKey(key) => Some(key),
            _ => None,
        }
    }
}

use FaultKind as K;
use FaultProcess as P;
use FaultSite as S;

/// A sensor-value fault of the I/O process.
const fn sensor(kind: FaultKind, name: &'static str) -> KindSpec {
    KindSpec {
        sensor: true,
        ..KindSpec::of(kind, name, S::Io)
    }
}

/// A loop-timing fault of `site`: late frames, budget breaches.
const fn loop_delay(
    kind: FaultKind,
    name: &'static str,
    site: FaultSite,
    d: LoopDelay,
) -> KindSpec {
    KindSpec {
        loop_delay: Some(d),
        magnitude: Magnitude::DELAY,
        holds_frames_back: true,
        timing: true,
        ..KindSpec::of(kind, name, site)
    }
}

/// A kill, freeze or restart of `process` by the launcher.
const fn process(kind: FaultKind, name: &'static str, process: FaultProcess) -> KindSpec {
    KindSpec {
        process: Some(process),
        ..KindSpec::of(kind, name, S::Launcher)
    }
}

/// A fault of the configuration, refused naming `key`.
const fn config(kind: FaultKind, name: &'static str, key: &'static str) -> KindSpec {
    KindSpec {
        evidence: Evidence::RefusedKey(key),
        ..KindSpec::of(kind, name, S::Configuration)
    }
}

/// A fault switch of the virtual drive.
const fn wire(kind: FaultKind, name: &'static str) -> KindSpec {
    KindSpec::of(kind, name, S::VirtualDrive)
}

/// Every kind's row, in the order of [`FaultKind`]'s variants ([`FaultKind::spec`] indexes it).
pub const KINDS: &[KindSpec] = &[
    // Sensor values, in the I/O process.
    sensor(K::AccelStuck, "accel_stuck"),
    sensor(K::AccelDropout, "accel_dropout"),
    KindSpec {
        magnitude: Magnitude::new(
            "m/s^2",
            1.0,
            500.0,
            "in [1, 500] m/s^2 (the frame's plausible range)",
        ),
        ..sensor(K::AccelSaturated, "accel_saturated")
    },
    KindSpec {
        magnitude: Magnitude::new("m/s^2", -100.0, 100.0, "in [-100, 100] m/s^2"),
        ..sensor(K::AccelBias, "accel_bias")
    },
    KindSpec {
        magnitude: Magnitude::new("m/s^2", 0.0, 100.0, "in (0, 100] m/s^2 rms").non_zero(),
        needs_duration: true,
        ..sensor(K::AccelNoise, "accel_noise")
    },
    sensor(K::AccelNan, "accel_nan"),
    KindSpec {
        magnitude: Magnitude::new("m", -0.5, 0.5, "in [-0.5, 0.5] m, non-zero").non_zero(),
        explains_force_limit: true,
        ..sensor(K::EncoderJump, "encoder_jump")
    },
    KindSpec {
        explains_force_limit: true,
        ..sensor(K::EncoderFrozen, "encoder_frozen")
    },
    sensor(K::LaserOutOfRange, "laser_out_of_range"),
    // Frames, in the I/O process.
    KindSpec {
        needs_duration: true,
        holds_frames_back: true,
        timing: true,
        drive_hold: Some(DriveHold::StaleLimit),
        ..KindSpec::of(K::FramesDropped, "frames_dropped", S::Io)
    },
    KindSpec {
        magnitude: Magnitude::DELAY,
        holds_frames_back: true,
        timing: true,
        ..KindSpec::of(K::FramesDelayed, "frames_delayed", S::Io)
    },
    KindSpec::of(K::FramesRepeated, "frames_repeated", S::Io),
    // Loop timing, in the I/O process and in the controller.
    loop_delay(K::IoLatency, "io_latency", S::Io, LoopDelay::Latency),
    loop_delay(K::IoJitter, "io_jitter", S::Io, LoopDelay::Jitter),
    loop_delay(
        K::ControllerLatency,
        "controller_latency",
        S::Controller,
        LoopDelay::Latency,
    ),
    loop_delay(
        K::ControllerJitter,
        "controller_jitter",
        S::Controller,
        LoopDelay::Jitter,
    ),
    // The launcher during the run.
    KindSpec {
        needs_duration: true,
        evidence: Evidence::LatencyShift,
        ..KindSpec::of(K::CpuHog, "cpu_hog", S::Launcher)
    },
    KindSpec {
        holds_frames_back: true,
        timing: true,
        ..process(K::KillIo, "kill_io", P::Io)
    },
    KindSpec {
        timing: true,
        drive_hold: Some(DriveHold::Watchdog),
        ..process(K::KillController, "kill_controller", P::Controller)
    },
    process(K::KillTrajectory, "kill_trajectory", P::Trajectory),
    KindSpec {
        needs_duration: true,
        holds_frames_back: true,
        timing: true,
        drive_hold: Some(DriveHold::Watchdog),
        ..process(K::FreezeIo, "freeze_io", P::Io)
    },
    KindSpec {
        needs_duration: true,
        timing: true,
        drive_hold: Some(DriveHold::Watchdog),
        never_resumes: true,
        ..process(K::FreezeController, "freeze_controller", P::Controller)
    },
    KindSpec {
        needs_duration: true,
        ..process(K::FreezeTrajectory, "freeze_trajectory", P::Trajectory)
    },
    KindSpec {
        holds_frames_back: true,
        timing: true,
        ..process(K::RestartIo, "restart_io", P::Io)
    },
    KindSpec {
        timing: true,
        drive_hold: Some(DriveHold::Watchdog),
        never_resumes: true,
        ..process(K::RestartController, "restart_controller", P::Controller)
    },
    process(K::RestartTrajectory, "restart_trajectory", P::Trajectory),
    KindSpec {
        evidence: Evidence::LeftBehind,
        ..KindSpec::of(K::KillLauncher, "kill_launcher", S::Launcher)
    },
    // The configuration, before the run.
    KindSpec {
        magnitude: Magnitude::new("m", 0.0, 10.0, "in (0, 10] m").non_zero(),
        ..config(K::MoveOutsideStroke, "move_outside_stroke", "move.target")
    },
    KindSpec {
        magnitude: Magnitude::new("m/s", -10.0, 0.0, "in [-10, 0] m/s"),
        ..config(K::LimitNonPositive, "limit_non_positive", "move.v_max")
    },
    config(K::LimitNan, "limit_nan", "move.a_max"),
    KindSpec {
        magnitude: Magnitude::new("m/s^3", 1.0, 1e5, "in [1, 1e5] m/s^3"),
        evidence: Evidence::PlannerRefusal,
        ..KindSpec::of(K::InfeasiblePlan, "infeasible_plan", S::Configuration)
    },
    // The launcher's rogue publisher and requests.
    KindSpec {
        magnitude: Magnitude::new("N", -1e5, 1e5, "in [-1e5, 1e5] N"),
        evidence: Evidence::PublisherRefused,
        ..KindSpec::of(K::SecondPublisher, "second_publisher", S::Launcher)
    },
    KindSpec {
        evidence: Evidence::CommandsRefused,
        ..KindSpec::of(K::MalformedRequest, "malformed_request", S::Launcher)
    },
    KindSpec {
        evidence: Evidence::CommandsRefused,
        ..KindSpec::of(K::OutOfOrderRequest, "out_of_order_request", S::Launcher)
    },
    // The other end of the EtherCAT cable.
    KindSpec {
        needs_duration: true,
        holds_frames_back: true,
        timing: true,
        drive_hold: Some(DriveHold::Watchdog),
        ..wire(K::CablePulled, "cable_pulled")
    },
    KindSpec {
        magnitude: Magnitude::new("frames", 1.0, 1000.0, "a whole number in [1, 1000] frames")
            .integer(),
        holds_frames_back: true,
        timing: true,
        ..wire(K::FramesLost, "frames_lost")
    },
    KindSpec {
        magnitude: Magnitude::new(
            "0x603F code",
            1.0,
            65535.0,
            "a CiA 402 error code, a whole number in [1, 65535]",
        )
        .integer(),
        drive_hold: Some(DriveHold::FaultReaction),
        ..wire(K::DriveFault, "drive_fault")
    },
    KindSpec {
        magnitude: Magnitude::new("frames", 1.0, 1000.0, "a whole number in [1, 1000] frames")
            .integer(),
        holds_frames_back: true,
        timing: true,
        ..wire(K::WorkingCounterError, "working_counter_error")
    },
];

// Row i is variant i: `spec` may index the table (checked when compiling).
const _: () = {
    let mut i = 0;
    while i < KINDS.len() {
        assert!(
            KINDS[i].kind as usize == i,
            "KINDS is not in FaultKind's order"
        );
        i += 1;
    }
};

impl FaultKind {
    /// Every kind, in declaration order (the kinds of [`KINDS`]).
    pub const ALL: [FaultKind; KINDS.len()] = {
        let mut all = [FaultKind::AccelStuck; KINDS.len()];
        let mut i = 0;
        while i < KINDS.len() {
            all[i] = KINDS[i].kind;
            i += 1;
        }
        all
    };

    /// This kind's row of [`KINDS`].
    #[inline]
    pub const fn spec(self) -> &'static KindSpec {
        &KINDS[self as usize]
    }

    /// The snake_case name used in files.
    pub fn name(self) -> &'static str {
        self.spec().name
    }

    /// Who injects it.
    pub fn site(self) -> FaultSite {
        self.spec().site
    }

    /// Unit of `magnitude`, or "-" when it is not used.
    pub fn magnitude_unit(self) -> &'static str {
        self.spec().magnitude.unit
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Position of `kind` among the variants, by an exhaustive match: a variant added without
    /// its row (and an entry here) does not compile.
    fn declared_index(kind: FaultKind) -> usize {
        use FaultKind::*;
        match kind {
            AccelStuck => 0,
            AccelDropout => 1,
            AccelSaturated => 2,
            AccelBias => 3,
            AccelNoise => 4,
            AccelNan => 5,
            EncoderJump => 6,
            EncoderFrozen => 7,
            LaserOutOfRange => 8,
            FramesDropped => 9,
            FramesDelayed => 10,
            FramesRepeated => 11,
            IoLatency => 12,
            IoJitter => 13,
            ControllerLatency => 14,
            ControllerJitter => 15,
            CpuHog => 16,
            KillIo => 17,
            KillController => 18,
            KillTrajectory => 19,
            FreezeIo => 20,
            FreezeController => 21,
            FreezeTrajectory => 22,
            RestartIo => 23,
            RestartController => 24,
            RestartTrajectory => 25,
            KillLauncher => 26,
            MoveOutsideStroke => 27,
            LimitNonPositive => 28,
            LimitNan => 29,
            InfeasiblePlan => 30,
            SecondPublisher => 31,
            MalformedRequest => 32,
            OutOfOrderRequest => 33,
            CablePulled => 34,
            FramesLost => 35,
            DriveFault => 36,
            WorkingCounterError => 37,
        }
    }

    #[test]
    fn one_row_per_kind_in_enum_order() {
        assert_eq!(
            KINDS.len(),
            declared_index(FaultKind::WorkingCounterError) + 1
        );
        for (i, k) in FaultKind::ALL.into_iter().enumerate() {
            assert_eq!(declared_index(k), i, "{k:?}");
            assert_eq!(k.spec().kind, k);
        }
    }

    #[test]
    fn a_rows_name_is_serdes() {
        #[derive(Serialize, Deserialize)]
        struct One {
            kind: FaultKind,
        }
        for k in FaultKind::ALL {
            let text = toml::to_string(&One { kind: k }).unwrap();
            assert_eq!(text.trim(), format!("kind = \"{}\"", k.name()));
            let back: One = toml::from_str(&text).unwrap();
            assert_eq!(back.kind, k);
        }
    }

    #[test]
    fn rows_are_consistent() {
        for s in KINDS {
            // Only the launcher kills, freezes and restarts processes: the kill_, freeze_ and
            // restart_ kinds but the launcher's own kill.
            let acts_on_a_process = ["kill_", "freeze_", "restart_"]
                .iter()
                .any(|p| s.name.starts_with(p))
                && s.kind != FaultKind::KillLauncher;
            assert_eq!(s.process.is_some(), acts_on_a_process, "{}", s.name);
            if s.process.is_some() {
                assert_eq!(s.site, FaultSite::Launcher, "{}", s.name);
            }
            // A loop delay is a timing fault of the process that sleeps, with a delay magnitude.
            if s.loop_delay.is_some() {
                assert!(matches!(s.site, FaultSite::Io | FaultSite::Controller));
                assert!(s.timing && s.magnitude.unit == "s", "{}", s.name);
            }
            assert_eq!(
                s.refused_key().is_some(),
                s.site == FaultSite::Configuration && s.kind != FaultKind::InfeasiblePlan,
                "{}",
                s.name
            );
            assert!(!(s.sensor && s.timing), "{}", s.name);
            assert_eq!(s.magnitude.unit == "-", s.magnitude.min.is_infinite());
        }
    }
}
