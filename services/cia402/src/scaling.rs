//! Scaling between SI units and drive units, per axis: force (N) to target torque (per mille of
//! rated torque, 0x6071) through the axis's force constant and back for torque actual (0x6077);
//! position (0x6064) and velocity (0x606C) counts to metres through counts per metre, with the
//! position's i32 wrap-around unwrapped; analog input channels (raw i16 to SI by scale and
//! offset).
//!
//! Owns the conversions and the checks of their parameters (typed errors naming the field and
//! the limit). It must not read process data or configuration files: the caller passes numbers
//! in and gets numbers out, in the cycle, without allocating.
//!
//! Conventions: a positive force is a positive torque (the force constant is > 0: a drive
//! mounted the other way round is configured on the drive, by its polarity object); per mille
//! values round half away from zero and saturate symmetrically at +-32767.

/// Largest per mille value sent: symmetric, so -F and F saturate alike.
pub const MAX_PER_MILLE: i16 = i16::MAX;

/// Largest rated torque 0x6076 can hold (u32 mN*m), N*m.
pub const MAX_RATED_TORQUE: f64 = u32::MAX as f64 / 1000.0;

/// Why a scaling was refused.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ScalingError {
    #[error("{field} = {value}: must be {limit}")]
    Invalid {
        field: &'static str,
        value: f64,
        limit: &'static str,
    },
    #[error(
        "rated torque: the drive's 0x6076 holds {read_mnm} mN*m, the configuration \
         {configured_mnm} mN*m (tolerance {tolerance_mnm} mN*m)"
    )]
    RatedTorqueMismatch {
        read_mnm: u32,
        configured_mnm: u32,
        tolerance_mnm: u32,
    },
    #[error(
        "force limit {force_limit} N is {per_mille:.0} per mille of rated torque: must be <= \
         32767 (target torque 0x6071 is an i16)"
    )]
    ForceLimitBeyondTargetTorque { force_limit: f64, per_mille: f64 },
}

fn positive(field: &'static str, value: f64) -> Result<(), ScalingError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ScalingError::Invalid {
            field,
            value,
            limit: "finite and > 0",
        })
    }
}

/// Whether a value had to be limited to fit its drive unit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Saturation {
    None,
    /// Clipped to the largest positive value.
    Positive,
    /// Clipped to the largest negative value.
    Negative,
    /// Not a number: sent as 0.
    NotFinite,
}

/// A target torque and whether it was saturated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TargetTorque {
    /// Per mille of rated torque (0x6071).
    pub per_mille: i16,
    pub saturation: Saturation,
}

/// Rounds and saturates to +-`max`.
fn to_i16(value: f64, max: i16) -> (i16, Saturation) {
    if value.is_nan() {
        return (0, Saturation::NotFinite);
    }
    let r = value.round();
    let m = f64::from(max);
    if r > m {
        (max, Saturation::Positive)
    } else if r < -m {
        (-max, Saturation::Negative)
    } else {
        (r as i16, Saturation::None)
    }
}

/// One axis's drive scaling.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveScaling {
    force_constant: f64,
    counts_per_metre: f64,
    rated_torque: f64,
}

impl DriveScaling {
    /// `force_constant` N per N*m (the linear force one N*m of motor torque gives),
    /// `counts_per_metre` encoder counts per metre of motor position, `rated_torque` N*m (what
    /// 1000 per mille is).
    pub fn new(
        force_constant: f64,
        counts_per_metre: f64,
        rated_torque: f64,
    ) -> Result<Self, ScalingError> {
        positive("force_constant", force_constant)?;
        positive("counts_per_metre", counts_per_metre)?;
        positive("rated_torque", rated_torque)?;
        if rated_torque > MAX_RATED_TORQUE {
            return Err(ScalingError::Invalid {
                field: "rated_torque",
                value: rated_torque,
                limit: "<= 4294967.295 N*m (0x6076 is a u32 of mN*m)",
            });
        }
        Ok(Self {
            force_constant,
            counts_per_metre,
            rated_torque,
        })
    }

    pub fn force_constant(&self) -> f64 {
        self.force_constant
    }

    pub fn counts_per_metre(&self) -> f64 {
        self.counts_per_metre
    }

    /// N*m.
    pub fn rated_torque(&self) -> f64 {
        self.rated_torque
    }

    /// The force of one per mille, N: the command's resolution.
    pub fn force_per_mille(&self) -> f64 {
        self.rated_torque * self.force_constant / 1000.0
    }

    /// Target torque (0x6071) for a force, N.
    pub fn force_to_target_torque(&self, force: f64) -> TargetTorque {
        let (per_mille, saturation) = to_i16(force / self.force_per_mille(), MAX_PER_MILLE);
        TargetTorque {
            per_mille,
            saturation,
        }
    }

    /// The force of a torque in per mille (torque actual 0x6077, or a target torque), N.
    pub fn per_mille_to_force(&self, per_mille: i16) -> f64 {
        f64::from(per_mille) * self.force_per_mille()
    }

    /// Motor position, m, of an unwrapped count ([`PositionUnwrapper::update`]).
    pub fn counts_to_metres(&self, counts: i64) -> f64 {
        counts as f64 / self.counts_per_metre
    }

    /// Motor velocity, m/s, of velocity actual (0x606C).
    pub fn counts_per_second_to_metres_per_second(&self, counts_per_s: i32) -> f64 {
        f64::from(counts_per_s) / self.counts_per_metre
    }

    /// Position actual (0x6064) of a motor position, m: the encoder's count, wrapping as an
    /// i32 counter does (what a drive sends).
    pub fn metres_to_position_actual(&self, x: f64) -> i32 {
        let counts = (x * self.counts_per_metre).round();
        // Wrap modulo 2^32 like the drive's counter; `as i64` saturates only beyond +-9.2e18.
        counts as i64 as i32
    }

    /// Velocity actual (0x606C) of a motor velocity, m/s, saturated to i32.
    pub fn metres_per_second_to_velocity_actual(&self, v: f64) -> i32 {
        // `as` saturates and maps NaN to 0.
        (v * self.counts_per_metre).round() as i32
    }

    /// Rated torque as 0x6076 holds it, mN*m.
    pub fn rated_torque_mnm(&self) -> u32 {
        (self.rated_torque * 1000.0).round() as u32
    }

    /// The rated torque the master read from the drive's 0x6076 against the configured one:
    /// equal within 0.1 % (at least 1 mN*m).
    pub fn check_rated_torque(&self, read_mnm: u32) -> Result<(), ScalingError> {
        let configured_mnm = self.rated_torque_mnm();
        let tolerance_mnm = (configured_mnm / 1000).max(1);
        if read_mnm.abs_diff(configured_mnm) > tolerance_mnm {
            return Err(ScalingError::RatedTorqueMismatch {
                read_mnm,
                configured_mnm,
                tolerance_mnm,
            });
        }
        Ok(())
    }

    /// A force limit, N, must be expressible as a target torque: else the drive's i16 would
    /// clip commands the plant allows.
    pub fn check_force_limit(&self, force_limit: f64) -> Result<(), ScalingError> {
        positive("force_limit", force_limit)?;
        let per_mille = force_limit / self.force_per_mille();
        if per_mille > f64::from(MAX_PER_MILLE) {
            return Err(ScalingError::ForceLimitBeyondTargetTorque {
                force_limit,
                per_mille,
            });
        }
        Ok(())
    }
}

/// Unwraps the i32 position counter (0x6064) into a continuous i64 count: a counter that
/// wraps from i32::MAX to i32::MIN moves one count, not 2^32.
///
/// The first sample is taken as it is; each next one adds its wrapping difference to the last.
/// Correct as long as the axis moves less than 2^31 counts between two samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PositionUnwrapper {
    last: Option<i32>,
    unwrapped: i64,
}

impl PositionUnwrapper {
    pub fn new() -> Self {
        Self::default()
    }

    /// The continuous count of `raw`, the newest position actual value.
    pub fn update(&mut self, raw: i32) -> i64 {
        self.unwrapped = match self.last {
            None => i64::from(raw),
            Some(last) => self.unwrapped + i64::from(raw.wrapping_sub(last)),
        };
        self.last = Some(raw);
        self.unwrapped
    }

    /// The last continuous count (`None` before the first sample).
    pub fn counts(&self) -> Option<i64> {
        self.last.map(|_| self.unwrapped)
    }

    /// Forgets the history: the next sample is taken as it is (after a drive's restart).
    pub fn reset(&mut self) {
        *self = Self::default();
    }
}

/// An analog input channel: value = offset + scale * raw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AnalogScaling {
    scale: f64,
    offset: f64,
}

impl AnalogScaling {
    /// `scale` in SI units per count (finite, not 0), `offset` in SI units (finite).
    pub fn new(scale: f64, offset: f64) -> Result<Self, ScalingError> {
        if !(scale.is_finite() && scale != 0.0) {
            return Err(ScalingError::Invalid {
                field: "scale",
                value: scale,
                limit: "finite and not 0",
            });
        }
        if !offset.is_finite() {
            return Err(ScalingError::Invalid {
                field: "offset",
                value: offset,
                limit: "finite",
            });
        }
        Ok(Self { scale, offset })
    }

    pub fn scale(&self) -> f64 {
        self.scale
    }

    pub fn offset(&self) -> f64 {
        self.offset
    }

    /// The SI value of a raw reading.
    pub fn value(&self, raw: i16) -> f64 {
        self.offset + self.scale * f64::from(raw)
    }

    /// A raw reading at either end of the i16 range: the terminal's over- or under-range (the
    /// value is not a measurement).
    pub fn at_range_limit(raw: i16) -> bool {
        raw == i16::MAX || raw == i16::MIN
    }

    /// The raw reading a terminal gives for `value` (the virtual terminal), rounded and
    /// saturated to the i16 range; a NaN reads as 0.
    pub fn raw(&self, value: f64) -> (i16, Saturation) {
        let counts = ((value - self.offset) / self.scale).round();
        if counts.is_nan() {
            return (0, Saturation::NotFinite);
        }
        if counts > f64::from(i16::MAX) {
            (i16::MAX, Saturation::Positive)
        } else if counts < f64::from(i16::MIN) {
            (i16::MIN, Saturation::Negative)
        } else {
            (counts as i16, Saturation::None)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The defaults of `ipc_types::ethercat`: 250 N per N*m, 1e6 counts/m, 40 N*m.
    fn axis() -> DriveScaling {
        DriveScaling::new(250.0, 1e6, 40.0).unwrap()
    }

    #[test]
    fn the_default_force_limit_is_1000_per_mille_in_steps_of_10_n() {
        let s = axis();
        assert_eq!(s.force_per_mille(), 10.0);
        assert_eq!(
            s.force_to_target_torque(1e4),
            TargetTorque {
                per_mille: 1000,
                saturation: Saturation::None
            }
        );
        assert_eq!(s.force_to_target_torque(-1e4).per_mille, -1000);
        assert_eq!(s.force_to_target_torque(14.9).per_mille, 1);
        assert_eq!(
            s.force_to_target_torque(15.0).per_mille,
            2,
            "half away from zero"
        );
        assert_eq!(s.force_to_target_torque(-15.0).per_mille, -2);
        assert_eq!(s.per_mille_to_force(-250), -2500.0);
        assert_eq!(s.rated_torque_mnm(), 40_000);
    }

    #[test]
    fn torque_beyond_the_i16_saturates_and_says_so() {
        let s = axis();
        assert_eq!(
            s.force_to_target_torque(1e6),
            TargetTorque {
                per_mille: 32767,
                saturation: Saturation::Positive
            }
        );
        assert_eq!(
            s.force_to_target_torque(-1e6),
            TargetTorque {
                per_mille: -32767,
                saturation: Saturation::Negative
            }
        );
        assert_eq!(
            s.force_to_target_torque(f64::INFINITY).saturation,
            Saturation::Positive
        );
        assert_eq!(
            s.force_to_target_torque(f64::NAN),
            TargetTorque {
                per_mille: 0,
                saturation: Saturation::NotFinite
            }
        );
        assert_eq!(
            s.force_to_target_torque(327_670.0).saturation,
            Saturation::None
        );
        assert_eq!(
            s.force_to_target_torque(327_675.0).saturation,
            Saturation::Positive
        );
    }

    #[test]
    fn bad_parameters_are_refused_naming_the_field_and_limit() {
        for (args, field) in [
            ((0.0, 1e6, 40.0), "force_constant"),
            ((f64::NAN, 1e6, 40.0), "force_constant"),
            ((250.0, -1.0, 40.0), "counts_per_metre"),
            ((250.0, 1e6, 0.0), "rated_torque"),
            ((250.0, 1e6, 5e6), "rated_torque"),
        ] {
            match DriveScaling::new(args.0, args.1, args.2) {
                Err(ScalingError::Invalid { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{args:?}: {other:?}"),
            }
        }
        let e = DriveScaling::new(250.0, 1e6, -3.0).unwrap_err();
        assert_eq!(e.to_string(), "rated_torque = -3: must be finite and > 0");
        assert!(matches!(
            AnalogScaling::new(0.0, 0.0),
            Err(ScalingError::Invalid { field: "scale", .. })
        ));
        assert!(matches!(
            AnalogScaling::new(1.0, f64::INFINITY),
            Err(ScalingError::Invalid {
                field: "offset",
                ..
            })
        ));
    }

    #[test]
    fn the_rated_torque_read_from_the_drive_is_checked() {
        let s = axis();
        s.check_rated_torque(40_000).unwrap();
        s.check_rated_torque(40_040).unwrap();
        let e = s.check_rated_torque(40_041).unwrap_err();
        assert_eq!(
            e,
            ScalingError::RatedTorqueMismatch {
                read_mnm: 40_041,
                configured_mnm: 40_000,
                tolerance_mnm: 40
            }
        );
        assert!(s.check_rated_torque(4_000).is_err());
        let tiny = DriveScaling::new(250.0, 1e6, 0.0004).unwrap();
        assert_eq!(tiny.rated_torque_mnm(), 0);
        tiny.check_rated_torque(1).unwrap();
        assert!(tiny.check_rated_torque(2).is_err());
    }

    #[test]
    fn a_force_limit_the_target_torque_cannot_express_is_refused() {
        let s = axis();
        s.check_force_limit(1e4).unwrap();
        s.check_force_limit(327_670.0).unwrap();
        let e = s.check_force_limit(4e5).unwrap_err();
        assert!(
            matches!(e, ScalingError::ForceLimitBeyondTargetTorque { per_mille, .. } if per_mille == 40_000.0)
        );
        assert!(e.to_string().contains("40000 per mille"), "{e}");
    }

    #[test]
    fn counts_and_metres() {
        let s = axis();
        assert_eq!(s.counts_to_metres(900_000), 0.9);
        assert_eq!(s.counts_per_second_to_metres_per_second(-2_000_000), -2.0);
        assert_eq!(s.metres_to_position_actual(0.9), 900_000);
        assert_eq!(s.metres_per_second_to_velocity_actual(2.0), 2_000_000);
        assert_eq!(s.metres_per_second_to_velocity_actual(1e9), i32::MAX);
        // 2148 m is beyond i32 at 1e6 counts/m: the counter wraps, as a drive's does.
        let raw = s.metres_to_position_actual(2148.0);
        assert_eq!(i64::from(raw), 2_148_000_000 - (1i64 << 32));
    }

    #[test]
    fn a_wrapping_counter_moves_one_count_not_two_to_the_32() {
        let mut u = PositionUnwrapper::new();
        assert_eq!(u.counts(), None);
        assert_eq!(u.update(i32::MAX - 1), i64::from(i32::MAX) - 1);
        assert_eq!(u.update(i32::MAX), i64::from(i32::MAX));
        assert_eq!(u.update(i32::MIN), i64::from(i32::MAX) + 1);
        assert_eq!(u.update(i32::MIN + 5), i64::from(i32::MAX) + 6);
        assert_eq!(u.update(i32::MAX), i64::from(i32::MAX), "and back down");
        u.reset();
        assert_eq!(u.update(-7), -7);
    }

    #[test]
    fn analog_channels() {
        // A +-10 V terminal (32767 counts = 10 V) on an accelerometer of 5 m/s^2 per V.
        let a = AnalogScaling::new(10.0 / 32767.0 * 5.0, -0.2).unwrap();
        assert!((a.value(32767) - 49.8).abs() < 1e-9);
        assert_eq!(a.value(0), -0.2);
        assert_eq!(a.raw(-0.2), (0, Saturation::None));
        assert_eq!(a.raw(1e3), (i16::MAX, Saturation::Positive));
        assert_eq!(a.raw(-1e3), (i16::MIN, Saturation::Negative));
        assert_eq!(a.raw(f64::NAN), (0, Saturation::NotFinite));
        assert!(AnalogScaling::at_range_limit(i16::MAX) && AnalogScaling::at_range_limit(i16::MIN));
        assert!(!AnalogScaling::at_range_limit(0));
    }

    proptest! {
        #[test]
        fn force_to_per_mille_and_back_is_within_half_a_step(
            force_constant in 1.0f64..1e4,
            rated_torque in 0.1f64..1e3,
            fraction in -1.0f64..1.0,
        ) {
            let s = DriveScaling::new(force_constant, 1e6, rated_torque).unwrap();
            let force = fraction * 32767.0 * s.force_per_mille();
            let t = s.force_to_target_torque(force);
            prop_assert_eq!(t.saturation, Saturation::None);
            let back = s.per_mille_to_force(t.per_mille);
            prop_assert!((back - force).abs() <= 0.5 * s.force_per_mille() * (1.0 + 1e-12),
                "{force} N -> {} per mille -> {back} N (step {} N)", t.per_mille, s.force_per_mille());
        }

        #[test]
        fn the_target_torque_is_monotonic_in_the_force(a in -1e6f64..1e6, b in -1e6f64..1e6) {
            let s = axis();
            let (lo, hi) = if a <= b { (a, b) } else { (b, a) };
            prop_assert!(s.force_to_target_torque(lo).per_mille <= s.force_to_target_torque(hi).per_mille);
        }

        #[test]
        fn unwrapping_across_the_i32_boundary_is_continuous(
            start in any::<i32>(),
            steps in prop::collection::vec(-1_000_000i32..1_000_000, 1..200),
        ) {
            let mut u = PositionUnwrapper::new();
            let mut truth = i64::from(start);
            prop_assert_eq!(u.update(start), truth);
            let mut raw = start;
            for step in steps {
                raw = raw.wrapping_add(step);
                truth += i64::from(step);
                prop_assert_eq!(u.update(raw), truth);
            }
        }

        #[test]
        fn the_virtual_encoder_and_the_unwrapper_agree_in_metres(
            x0 in -1e4f64..1e4,
            moves in prop::collection::vec(-10.0f64..10.0, 1..50),
        ) {
            // At 1e6 counts/m, +-1e4 m wraps the i32 counter several times.
            let s = axis();
            let mut u = PositionUnwrapper::new();
            let mut x = x0;
            u.update(s.metres_to_position_actual(x));
            let offset = s.counts_to_metres(u.counts().unwrap()) - x;
            for dx in moves {
                x += dx;
                let measured = s.counts_to_metres(u.update(s.metres_to_position_actual(x))) - offset;
                prop_assert!((measured - x).abs() < 1e-6 + 1e-12 * x.abs(), "{measured} vs {x}");
            }
        }
    }
}
