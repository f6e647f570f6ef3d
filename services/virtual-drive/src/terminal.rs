//! The analog input terminal behind one emulated SubDevice: two 16-bit channels (0x6000,
//! 0x6010, each a status word and a value, as an EL31xx has them) that carry an axis's load
//! accelerometer and laser.
//!
//! Owns the conversion of a sensor reading into the channel's raw value through the launch
//! file's scale and offset ([`AnalogScaling::raw`]) and the status bits, written through the
//! dictionary's current TxPDO layout. It must not sample the machine: the bus passes the
//! readings in.
//!
//! # Status word (subindex 1)
//! | bit | meaning |
//! | --- | --- |
//! | 0 | underrange: the value is below what the i16 holds (raw reads i16::MIN) |
//! | 1 | overrange: above it (raw reads i16::MAX) |
//! | 6 | error: the value is not a measurement |
//!
//! A laser without a reading (its target outside the window) reads i16::MAX with overrange
//! and error set, which the master's [`AnalogScaling::at_range_limit`] refuses as a value.

use flexaxis_cia402::{AnalogScaling, Saturation};
use flexaxis_esc::coe::{analog, ObjectDictionary, PdoDirection, ProcessDataLayout};
use flexaxis_esc::sii::DeviceDescription;
use flexaxis_esc::{AlState, SubDevice};
use flexaxis_io::SensorReading;

use crate::shared_coe::{generated_subdevice, DeviceBuildError, SharedCoe, INPUTS_SM};

/// The terminal's channels.
pub const CHANNELS: usize = 2;

/// Status bit 0.
pub const STATUS_UNDERRANGE: u16 = 1 << 0;
/// Status bit 1.
pub const STATUS_OVERRANGE: u16 = 1 << 1;
/// Status bit 6.
pub const STATUS_ERROR: u16 = 1 << 6;

/// What a channel measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signal {
    /// The load acceleration a2, m/s^2.
    Acceleration,
    /// The load position the laser reads, m.
    Laser,
}

/// The source of one channel: which axis, which signal, how it is scaled.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChannelSource {
    pub axis: usize,
    pub signal: Signal,
    pub scaling: AnalogScaling,
}

/// One analog input terminal.
#[derive(Debug)]
pub struct AnalogTerminal {
    coe: SharedCoe,
    channels: [Option<ChannelSource>; CHANNELS],
    layout: Option<ProcessDataLayout>,
    object_errors: u64,
}

impl AnalogTerminal {
    /// The terminal and its SubDevice (flexaxis's generated terminal SII and dictionary), in
    /// INIT; a channel without a source reads 0.
    pub fn new(
        channels: [Option<ChannelSource>; CHANNELS],
    ) -> Result<(Self, SubDevice), DeviceBuildError> {
        let (subdevice, coe) = generated_subdevice(
            "analog terminal",
            &DeviceDescription::flexaxis_analog_terminal(),
            ObjectDictionary::flexaxis_analog_terminal(),
        )?;
        Ok((
            Self {
                coe,
                channels,
                layout: None,
                object_errors: 0,
            },
            subdevice,
        ))
    }

    pub fn channels(&self) -> &[Option<ChannelSource>; CHANNELS] {
        &self.channels
    }

    pub fn coe(&self) -> &SharedCoe {
        &self.coe
    }

    /// Dictionary accesses that failed.
    pub fn object_errors(&self) -> u64 {
        self.object_errors
    }

    /// The (status, raw) of a channel for `readings` (one per axis).
    pub fn channel_value(source: &ChannelSource, readings: &[SensorReading]) -> (u16, i16) {
        let Some(reading) = readings.get(source.axis) else {
            return (STATUS_ERROR, 0);
        };
        let value = match source.signal {
            Signal::Acceleration => Some(reading.a2),
            Signal::Laser => reading.laser,
        };
        let Some(value) = value else {
            return (STATUS_OVERRANGE | STATUS_ERROR, i16::MAX);
        };
        let (raw, saturation) = source.scaling.raw(value);
        let status = match saturation {
            Saturation::None => 0,
            Saturation::Positive => STATUS_OVERRANGE | STATUS_ERROR,
            Saturation::Negative => STATUS_UNDERRANGE | STATUS_ERROR,
            Saturation::NotFinite => STATUS_ERROR,
        };
        (status, raw)
    }

    /// Fills the TxPDO of `device` from `readings`. Nothing before SAFE-OP.
    pub fn write_inputs(&mut self, device: &mut SubDevice, readings: &[SensorReading]) {
        if !matches!(device.al_state(), AlState::SafeOp | AlState::Op) {
            self.layout = None;
            return;
        }
        let mut server = self.coe.lock();
        let dictionary = server.dictionary_mut();
        if self.layout.is_none() {
            match dictionary.process_data_layout(PdoDirection::Tx) {
                Ok(layout) => self.layout = Some(layout),
                Err(_) => {
                    self.object_errors += 1;
                    return;
                }
            }
        }
        for (object, source) in [analog::ACCELEROMETER, analog::LASER]
            .into_iter()
            .zip(&self.channels)
        {
            let (status, raw) = source
                .as_ref()
                .map_or((0, 0), |s| Self::channel_value(s, readings));
            let written = dictionary
                .set(object, analog::STATUS, status)
                .and_then(|()| dictionary.set(object, analog::VALUE, raw));
            self.object_errors += u64::from(written.is_err());
        }
        let layout = self.layout.as_ref().expect("laid out above");
        if let Some(buffer) = device.inputs_mut(INPUTS_SM) {
            if buffer.len() >= layout.byte_length()
                && dictionary.write_process_data(layout, buffer).is_err()
            {
                self.object_errors += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn reading(a2: f64, laser: Option<f64>) -> SensorReading {
        SensorReading {
            x1: 0.0,
            v1: 0.0,
            v1_valid: false,
            a2,
            laser,
        }
    }

    fn source(signal: Signal, scale: f64, offset: f64) -> ChannelSource {
        ChannelSource {
            axis: 0,
            signal,
            scaling: AnalogScaling::new(scale, offset).unwrap(),
        }
    }

    #[test]
    fn a_missing_or_saturated_value_is_flagged_at_the_range_limit() {
        let laser = source(Signal::Laser, 1e-5, 0.9);
        assert_eq!(
            AnalogTerminal::channel_value(&laser, &[reading(0.0, None)]),
            (STATUS_OVERRANGE | STATUS_ERROR, i16::MAX)
        );
        assert_eq!(
            AnalogTerminal::channel_value(&laser, &[reading(0.0, Some(2.0))]),
            (STATUS_OVERRANGE | STATUS_ERROR, i16::MAX)
        );
        assert_eq!(
            AnalogTerminal::channel_value(&laser, &[reading(0.0, Some(-2.0))]),
            (STATUS_UNDERRANGE | STATUS_ERROR, i16::MIN)
        );
        let accel = source(Signal::Acceleration, 0.01, 0.0);
        assert_eq!(
            AnalogTerminal::channel_value(&accel, &[reading(f64::NAN, None)]),
            (STATUS_ERROR, 0)
        );
        assert_eq!(
            AnalogTerminal::channel_value(&accel, &[]),
            (STATUS_ERROR, 0),
            "no such axis"
        );
        assert!(AnalogScaling::at_range_limit(i16::MAX));
    }

    proptest! {
        #[test]
        fn a_value_in_range_reads_back_within_half_a_count(
            value in -300.0f64..300.0,
            scale in 0.01f64..1.0,
            offset in -10.0f64..10.0,
        ) {
            let accel = source(Signal::Acceleration, scale, offset);
            let (status, raw) = AnalogTerminal::channel_value(&accel, &[reading(value, None)]);
            prop_assert_eq!(status, 0);
            prop_assert!((accel.scaling.value(raw) - value).abs() <= scale / 2.0 + 1e-9);
        }
    }
}
