//! The configuration of the I/O backend and of each axis's EtherCAT devices: which backend the
//! I/O process runs (`[io]`), the network interface of the EtherCAT master (`[io.ethercat]`),
//! each axis's CiA 402 drive and its scaling (`[drive]`, or `[axis.drive]` in a machine file)
//! and the analog input channels of its load accelerometer and laser (`[sensors.ethercat]`,
//! `[axis.sensors.ethercat]`).
//!
//! ```toml
//! [io]
//! backend = "ethercat"        # or "sim" (the default: the plant simulated in the I/O process)
//! [io.ethercat]
//! interface = "eth0"          # required with ethercat
//!
//! [[axis]]
//! name = "x"
//! [axis.drive]
//! subdevice = "AKD"           # or position = 0 (the SubDevice's place on the ring); one of them
//! force_constant = 250.0      # N per N*m
//! counts_per_metre = 1e6
//! rated_torque = 40.0         # N*m (the master reads 0x6076 and checks it against this)
//! [axis.sensors.ethercat.accelerometer]
//! position = 1                # or subdevice = "EL3102"
//! channel = 0                 # the terminal's analog inputs, counted from 0
//! scale = 1.5e-3              # SI units (m/s^2, m) per count
//! offset = 0.0                # SI units
//! ```
//!
//! A `sim` run needs none of it: every table is optional, the drive's scaling has defaults (the
//! virtual drive's), and a SubDevice and the accelerometer are required only with
//! `backend = "ethercat"`. Values given are checked whatever the backend. It owns parsing and
//! validation; it must not open interfaces or talk to devices.

use crate::config::{out_of_range, positive, ConfigError};
use serde::{Deserialize, Serialize};
use std::fmt;

/// Bytes a [`Name`] holds (ethercrab keeps a SubDevice's name in 64 bytes).
pub const NAME_CAPACITY: usize = 64;

/// Longest network interface name, bytes (Linux's IFNAMSIZ - 1).
pub const MAX_INTERFACE_NAME: usize = 15;

/// Largest rated torque 0x6076 holds (u32 mN*m), N*m.
pub const MAX_RATED_TORQUE: f64 = u32::MAX as f64 / 1000.0;

/// Largest target torque 0x6071 carries (i16), per mille of rated torque.
pub const MAX_TARGET_TORQUE_PER_MILLE: f64 = i16::MAX as f64;

/// A name of at most [`NAME_CAPACITY`] bytes, stored inline so the sections stay `Copy`; it
/// reads and writes as a TOML string.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Name {
    len: u8,
    bytes: [u8; NAME_CAPACITY],
}

/// A name longer than [`NAME_CAPACITY`] bytes.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{name:?} is {len} bytes: a name holds at most {NAME_CAPACITY}")]
pub struct NameTooLong {
    pub name: String,
    pub len: usize,
}

impl Name {
    pub fn new(name: &str) -> Result<Self, NameTooLong> {
        let len = name.len();
        if len > NAME_CAPACITY {
            return Err(NameTooLong {
                name: name.to_string(),
                len,
            });
        }
        let mut bytes = [0; NAME_CAPACITY];
        bytes[..len].copy_from_slice(name.as_bytes());
        Ok(Self {
            len: len as u8,
            bytes,
        })
    }

    pub fn as_str(&self) -> &str {
        std::str::from_utf8(&self.bytes[..self.len as usize]).expect("built from a str")
    }
}

impl fmt::Debug for Name {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(self.as_str(), f)
    }
}

impl fmt::Display for Name {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl Serialize for Name {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

impl<'de> Deserialize<'de> for Name {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        Name::new(&s).map_err(serde::de::Error::custom)
    }
}

/// Which backend the I/O process runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum IoBackend {
    /// The machine model simulated inside the I/O process.
    #[default]
    Sim,
    /// Real (or virtual) drives and terminals over EtherCAT.
    Ethercat,
}

impl IoBackend {
    pub fn name(self) -> &'static str {
        match self {
            IoBackend::Sim => "sim",
            IoBackend::Ethercat => "ethercat",
        }
    }
}

/// `[io.ethercat]`: the EtherCAT master. Its cycle is the controller's (`controller.rate_hz`),
/// and the drives' sync-manager watchdog is `runtime.watchdog_ms`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct EthercatSection {
    /// Network interface the master sends its frames on (raw socket: CAP_NET_RAW or root).
    /// Required with `backend = "ethercat"`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub interface: Option<Name>,
}

/// `[io]`: the I/O process's backend.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct IoSection {
    /// `sim` or `ethercat`. Default sim.
    pub backend: IoBackend,
    pub ethercat: EthercatSection,
}

impl IoSection {
    pub fn is_ethercat(&self) -> bool {
        self.backend == IoBackend::Ethercat
    }

    /// Checks the interface (when given; required with the ethercat backend): Linux's rules
    /// for a device name (non-empty, at most 15 bytes, not `.` or `..`, no `/`, `:`,
    /// whitespace or control characters).
    pub fn validate(&self) -> Result<(), ConfigError> {
        const KEY: &str = "io.ethercat.interface";
        let Some(name) = self.ethercat.interface else {
            if self.is_ethercat() {
                return Err(out_of_range(
                    KEY,
                    "missing",
                    "given when io.backend = \"ethercat\"",
                ));
            }
            return Ok(());
        };
        let s = name.as_str();
        let limit = if s.is_empty() {
            Some("a non-empty interface name".to_string())
        } else if s.len() > MAX_INTERFACE_NAME {
            Some(format!(
                "at most {MAX_INTERFACE_NAME} bytes (IFNAMSIZ - 1), not {}",
                s.len()
            ))
        } else if s == "." || s == ".." {
            Some("an interface name, not . or ..".to_string())
        } else if s
            .chars()
            .any(|c| c == '/' || c == ':' || c.is_whitespace() || c.is_control())
        {
            Some("an interface name without '/', ':', whitespace or control characters".into())
        } else {
            None
        };
        match limit {
            Some(limit) => Err(out_of_range(KEY, format!("{s:?}"), limit)),
            None => Ok(()),
        }
    }
}

/// Where a SubDevice is on the EtherCAT network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SubDeviceAddress {
    /// By the name in its EEPROM (ethercrab's `SubDevice::name`).
    Name(Name),
    /// By its place on the ring, from 0 (the first after the master).
    Position(u16),
}

impl fmt::Display for SubDeviceAddress {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SubDeviceAddress::Name(n) => write!(f, "SubDevice {:?}", n.as_str()),
            SubDeviceAddress::Position(p) => write!(f, "SubDevice at position {p}"),
        }
    }
}

fn address(subdevice: Option<Name>, position: Option<u16>) -> Option<SubDeviceAddress> {
    match (subdevice, position) {
        (Some(n), _) => Some(SubDeviceAddress::Name(n)),
        (None, Some(p)) => Some(SubDeviceAddress::Position(p)),
        (None, None) => None,
    }
}

/// The keys of one table, for errors that name them.
struct Keys {
    subdevice: &'static str,
    position: &'static str,
}

/// Exactly one of `subdevice`, `position` (none is accepted when `required` is false).
fn check_address(
    keys: &Keys,
    subdevice: Option<Name>,
    position: Option<u16>,
    required: Option<&str>,
) -> Result<(), ConfigError> {
    match (subdevice, position) {
        (Some(_), Some(p)) => Err(out_of_range(
            keys.position,
            p,
            format!(
                "absent when {} is given (a SubDevice is named by one of them)",
                keys.subdevice
            ),
        )),
        (Some(n), None) if n.as_str().is_empty() => Err(out_of_range(
            keys.subdevice,
            "\"\"",
            "a non-empty SubDevice name",
        )),
        (None, None) => match required {
            Some(why) => Err(out_of_range(
                keys.subdevice,
                "missing",
                format!("given (or {}) {why}", keys.position),
            )),
            None => Ok(()),
        },
        _ => Ok(()),
    }
}

/// The drive's scaling defaults (the virtual drive's, and a plausible linear axis): a 10:1
/// gearbox onto a pinion of 40 mm radius gives 250 N per N*m; a 40 N*m rated torque is then
/// 10 kN, the flexible axis's default force limit, at 1000 per mille, so a command has a
/// resolution of 10 N (0.1 % of the limit); an encoder of 1 um per count (1e6 counts/m) is
/// the sensors' default resolution.
pub const DEFAULT_FORCE_CONSTANT: f64 = 250.0;
/// See [`DEFAULT_FORCE_CONSTANT`].
pub const DEFAULT_COUNTS_PER_METRE: f64 = 1e6;
/// See [`DEFAULT_FORCE_CONSTANT`].
pub const DEFAULT_RATED_TORQUE: f64 = 40.0;

/// `[drive]` (`[axis.drive]`): the axis's CiA 402 drive in cyclic synchronous torque mode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DriveSection {
    /// The drive's SubDevice name; this or `position` is required with the ethercat backend.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub subdevice: Option<Name>,
    /// The drive's place on the ring, from 0.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub position: Option<u16>,
    /// Linear force per motor torque, N per N*m (> 0). Default 250.
    pub force_constant: f64,
    /// Encoder counts per metre of motor position x1 (> 0). Default 1e6 (1 um per count).
    pub counts_per_metre: f64,
    /// Rated torque, N*m (> 0): what 1000 per mille of the target torque (0x6071) and torque
    /// actual (0x6077) is. The master reads the drive's 0x6076 (mN*m) and refuses a drive whose
    /// value differs from this. Default 40.
    pub rated_torque: f64,
}

impl Default for DriveSection {
    fn default() -> Self {
        Self {
            subdevice: None,
            position: None,
            force_constant: DEFAULT_FORCE_CONSTANT,
            counts_per_metre: DEFAULT_COUNTS_PER_METRE,
            rated_torque: DEFAULT_RATED_TORQUE,
        }
    }
}

impl DriveSection {
    /// Where the drive is (`None`: not given, which validation allows only with `sim`).
    pub fn address(&self) -> Option<SubDeviceAddress> {
        address(self.subdevice, self.position)
    }

    /// The force of one per mille of rated torque, N.
    pub fn force_per_mille(&self) -> f64 {
        self.rated_torque * self.force_constant / 1000.0
    }

    /// Checks the keys (a SubDevice required with the ethercat backend), and that the axis's
    /// force limit, N, is a target torque the i16 of 0x6071 can carry.
    pub fn validate(&self, io: &IoSection, force_limit: f64) -> Result<(), ConfigError> {
        check_address(
            &Keys {
                subdevice: "drive.subdevice",
                position: "drive.position",
            },
            self.subdevice,
            self.position,
            io.is_ethercat().then_some("when io.backend = \"ethercat\""),
        )?;
        positive("drive.force_constant", self.force_constant)?;
        positive("drive.counts_per_metre", self.counts_per_metre)?;
        positive("drive.rated_torque", self.rated_torque)?;
        if self.rated_torque > MAX_RATED_TORQUE {
            return Err(out_of_range(
                "drive.rated_torque",
                self.rated_torque,
                format!("<= {MAX_RATED_TORQUE} N*m (0x6076 is a u32 of mN*m)"),
            ));
        }
        let per_mille = force_limit / self.force_per_mille();
        if per_mille > MAX_TARGET_TORQUE_PER_MILLE {
            let least = force_limit * 1000.0 / (MAX_TARGET_TORQUE_PER_MILLE * self.force_constant);
            return Err(out_of_range(
                "drive.rated_torque",
                self.rated_torque,
                format!(
                    ">= {least:.6} N*m: the force limit {force_limit} N at drive.force_constant \
                     = {} N per N*m is {per_mille:.0} per mille, beyond the 32767 of target \
                     torque 0x6071 (an i16)",
                    self.force_constant
                ),
            ));
        }
        Ok(())
    }
}

/// One analog input channel of an EtherCAT terminal: value = offset + scale * raw (raw the
/// channel's signed 16-bit reading).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnalogChannelSection {
    /// The terminal's SubDevice name; this or `position` is required.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub subdevice: Option<Name>,
    /// The terminal's place on the ring, from 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position: Option<u16>,
    /// The channel among the terminal's analog inputs, from 0.
    pub channel: u8,
    /// SI units (m/s^2, m) per count; finite, not 0.
    pub scale: f64,
    /// SI units. Default 0.
    #[serde(default)]
    pub offset: f64,
}

impl AnalogChannelSection {
    /// Where the terminal is (always `Some` once validated).
    pub fn address(&self) -> Option<SubDeviceAddress> {
        address(self.subdevice, self.position)
    }

    /// The SI value of a raw reading.
    pub fn value(&self, raw: i16) -> f64 {
        self.offset + self.scale * f64::from(raw)
    }
}

/// `[sensors.ethercat]` (`[axis.sensors.ethercat]`): where the axis's analog sensors are.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct EthercatSensorsSection {
    /// The load accelerometer, m/s^2. Required on a flexible axis with the ethercat backend
    /// (acceleration feedback reads it); absent on a rigid axis: a2 reads 0.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub accelerometer: Option<AnalogChannelSection>,
    /// The verification laser, m. Optional: absent, the laser never reads valid.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub laser: Option<AnalogChannelSection>,
}

impl EthercatSensorsSection {
    pub fn is_empty(&self) -> bool {
        self.accelerometer.is_none() && self.laser.is_none()
    }

    /// Checks each channel given; with the ethercat backend a flexible axis needs its
    /// accelerometer.
    pub fn validate(&self, io: &IoSection, flexible: bool) -> Result<(), ConfigError> {
        const ACCEL: [&str; 4] = [
            "sensors.ethercat.accelerometer.subdevice",
            "sensors.ethercat.accelerometer.position",
            "sensors.ethercat.accelerometer.scale",
            "sensors.ethercat.accelerometer.offset",
        ];
        const LASER: [&str; 4] = [
            "sensors.ethercat.laser.subdevice",
            "sensors.ethercat.laser.position",
            "sensors.ethercat.laser.scale",
            "sensors.ethercat.laser.offset",
        ];
        if io.is_ethercat() && flexible && self.accelerometer.is_none() {
            return Err(out_of_range(
                "sensors.ethercat.accelerometer",
                "missing",
                "given on a flexible axis when io.backend = \"ethercat\" (acceleration \
                 feedback reads the load accelerometer)",
            ));
        }
        for (channel, keys) in [(&self.accelerometer, ACCEL), (&self.laser, LASER)] {
            let Some(c) = channel else { continue };
            check_address(
                &Keys {
                    subdevice: keys[0],
                    position: keys[1],
                },
                c.subdevice,
                c.position,
                Some("for a channel"),
            )?;
            if !(c.scale.is_finite() && c.scale != 0.0) {
                return Err(out_of_range(keys[2], c.scale, "finite and not 0"));
            }
            crate::config::finite(keys[3], c.offset)?;
        }
        if let (Some(a), Some(l)) = (&self.accelerometer, &self.laser) {
            if a.address() == l.address() && a.channel == l.channel {
                return Err(out_of_range(
                    "sensors.ethercat.laser.channel",
                    l.channel,
                    "another channel than the accelerometer's on the same SubDevice",
                ));
            }
        }
        Ok(())
    }
}

/// One axis's EtherCAT devices, validated.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct AxisIo {
    pub drive: DriveSection,
    #[serde(default)]
    pub sensors: EthercatSensorsSection,
}

impl AxisIo {
    /// Checks the axis's drive and sensor channels (`force_limit`, N, the axis plant's).
    pub fn validate(
        &self,
        io: &IoSection,
        force_limit: f64,
        flexible: bool,
    ) -> Result<(), ConfigError> {
        self.drive.validate(io, force_limit)?;
        self.sensors.validate(io, flexible)
    }
}

/// The I/O backend of a run, resolved: the `[io]` section and each axis's devices.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct IoParams {
    pub backend: IoBackend,
    #[serde(default)]
    pub ethercat: EthercatSection,
    /// Per axis, in the order of the machine's axes.
    pub axes: Vec<AxisIo>,
}

impl IoParams {
    pub fn new(section: IoSection, axes: Vec<AxisIo>) -> Self {
        Self {
            backend: section.backend,
            ethercat: section.ethercat,
            axes,
        }
    }

    pub fn section(&self) -> IoSection {
        IoSection {
            backend: self.backend,
            ethercat: self.ethercat,
        }
    }

    /// The EtherCAT interface (`None` unless given; always given with the ethercat backend).
    pub fn interface(&self) -> Option<&str> {
        self.ethercat.interface.as_ref().map(Name::as_str)
    }
}

/// The virtual drive's accelerometer channels: +-50 g on the i16 range, m/s^2 per count.
pub const VIRTUAL_ACCEL_SCALE: f64 = 490.0 / 32767.0;
/// The virtual drive's laser channels: 10 um per count (+-0.33 m around the channel's
/// offset), m per count.
pub const VIRTUAL_LASER_SCALE: f64 = 1e-5;

impl IoParams {
    /// The bus the virtual drive emulates, for every axis whose drive has no address: axis
    /// `i`'s drive at position `2i`, and at `2i + 1` an analog terminal with its accelerometer
    /// on channel 0 ([`VIRTUAL_ACCEL_SCALE`]) and its laser on channel 1
    /// ([`VIRTUAL_LASER_SCALE`], offset `laser_centres[i]`, m: where its window is centred).
    /// Axes that name their devices keep them.
    pub fn fill_virtual_bus(&mut self, laser_centres: &[f64]) {
        for (i, a) in self.axes.iter_mut().enumerate() {
            if a.drive.address().is_some() {
                continue;
            }
            let (drive, terminal) = (2 * i as u16, 2 * i as u16 + 1);
            a.drive.position = Some(drive);
            a.sensors.accelerometer = Some(AnalogChannelSection {
                subdevice: None,
                position: Some(terminal),
                channel: 0,
                scale: VIRTUAL_ACCEL_SCALE,
                offset: 0.0,
            });
            a.sensors.laser = Some(AnalogChannelSection {
                subdevice: None,
                position: Some(terminal),
                channel: 1,
                scale: VIRTUAL_LASER_SCALE,
                offset: laser_centres.get(i).copied().unwrap_or(0.0),
            });
        }
    }
}

/// No two axes on one drive, no two sensors on one channel: the first repeat, as (index of
/// the axis, the key, the value, the limit).
pub(crate) fn check_distinct_devices(
    names: &[&str],
    axes: &[AxisIo],
) -> Result<(), (usize, &'static str, String, String)> {
    for (i, a) in axes.iter().enumerate() {
        if let Some(addr) = a.drive.address() {
            if let Some(j) = axes[..i]
                .iter()
                .position(|b| b.drive.address() == Some(addr))
            {
                let key = if a.drive.subdevice.is_some() {
                    "drive.subdevice"
                } else {
                    "drive.position"
                };
                return Err((
                    i,
                    key,
                    addr.to_string(),
                    format!("another SubDevice than axis `{}`'s drive", names[j]),
                ));
            }
        }
        for (channel, key) in [
            (
                &a.sensors.accelerometer,
                "sensors.ethercat.accelerometer.channel",
            ),
            (&a.sensors.laser, "sensors.ethercat.laser.channel"),
        ] {
            let Some(c) = channel else { continue };
            let taken = axes[..i].iter().position(|b| {
                [&b.sensors.accelerometer, &b.sensors.laser]
                    .into_iter()
                    .flatten()
                    .any(|o| o.address() == c.address() && o.channel == c.channel)
            });
            if let Some(j) = taken {
                return Err((
                    i,
                    key,
                    c.channel.to_string(),
                    format!(
                        "a channel no other axis reads (axis `{}` reads channel {} of the same SubDevice)",
                        names[j], c.channel
                    ),
                ));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::machine_config::MachineConfig;
    use crate::Config;

    const ETHERCAT: &str = "[io]\nbackend = \"ethercat\"\n[io.ethercat]\ninterface = \"eth0\"\n";
    const ACCEL: &str =
        "[sensors.ethercat.accelerometer]\nposition = 1\nchannel = 0\nscale = 1e-3\n";

    /// The error of a single-axis file, as text.
    fn single_error(text: &str) -> String {
        Config::from_toml_str(text)
            .unwrap()
            .validate()
            .unwrap_err()
            .to_string()
    }

    fn refused(text: &str, key: &str, limit: &str) {
        let e = single_error(text);
        assert!(
            e.contains(&format!("`{key}`")) && e.contains(limit),
            "{text}\n expected `{key}` ... {limit}, got: {e}"
        );
    }

    #[test]
    fn a_sim_run_needs_none_of_it() {
        let c = Config::default();
        c.validate().unwrap();
        assert_eq!(c.io.backend, IoBackend::Sim);
        assert_eq!(c.io.ethercat.interface, None);
        assert_eq!(c.drive, DriveSection::default());
        assert_eq!(c.drive.address(), None);
        assert!(c.sensors.ethercat.is_empty());
        assert_eq!(c.drive.force_per_mille(), 10.0, "10 kN is 1000 per mille");
        let m = MachineConfig::from_single(&c);
        assert_eq!(m.io.backend, IoBackend::Sim);
        assert_eq!(m.io.axes, [AxisIo::default()]);
    }

    #[test]
    fn the_single_axis_form_parses_and_resolves() {
        let text = format!(
            "{ETHERCAT}[drive]\nsubdevice = \"AKD\"\nforce_constant = 100.0\n\
             counts_per_metre = 2.5e5\nrated_torque = 120.0\n{ACCEL}offset = 0.25\n\
             [sensors.ethercat.laser]\nsubdevice = \"EL3102\"\nchannel = 1\nscale = 3e-7\n"
        );
        let m = MachineConfig::from_toml_str(&text).unwrap();
        assert_eq!(m.io.interface(), Some("eth0"));
        assert_eq!(m.io.backend, IoBackend::Ethercat);
        let a = &m.io.axes[0];
        assert_eq!(
            a.drive.address(),
            Some(SubDeviceAddress::Name(Name::new("AKD").unwrap()))
        );
        assert_eq!(
            (
                a.drive.force_constant,
                a.drive.counts_per_metre,
                a.drive.rated_torque
            ),
            (100.0, 2.5e5, 120.0)
        );
        let acc = a.sensors.accelerometer.unwrap();
        assert_eq!(acc.address(), Some(SubDeviceAddress::Position(1)));
        assert_eq!((acc.channel, acc.scale, acc.offset), (0, 1e-3, 0.25));
        assert_eq!(acc.value(1000), 1.25);
        let laser = a.sensors.laser.unwrap();
        assert_eq!(laser.offset, 0.0, "offset defaults to 0");
        assert_eq!(laser.channel, 1);
    }

    #[test]
    fn the_machine_form_parses_and_resolves_per_axis() {
        let text = format!(
            "{ETHERCAT}
[[axis]]
name = \"x\"
[axis.drive]
position = 0
[axis.sensors.ethercat.accelerometer]
position = 2
channel = 0
scale = 1e-3
[axis.sensors.ethercat.laser]
position = 2
channel = 1
scale = 1e-6

[[axis]]
name = \"y\"
model = \"rigid\"
[axis.drive]
position = 1
rated_torque = 20.0

[move.start]
x = 0.0
y = 0.0
"
        );
        let m = MachineConfig::from_toml_str(&text).unwrap();
        assert_eq!(m.io.axes.len(), 2);
        assert_eq!(
            m.io.axes[0].drive.address(),
            Some(SubDeviceAddress::Position(0))
        );
        assert_eq!(m.io.axes[0].sensors.laser.unwrap().channel, 1);
        assert_eq!(
            m.io.axes[1].drive.address(),
            Some(SubDeviceAddress::Position(1))
        );
        assert_eq!(m.io.axes[1].drive.rated_torque, 20.0);
        assert_eq!(m.io.axes[1].drive.force_constant, DEFAULT_FORCE_CONSTANT);
        assert!(
            m.io.axes[1].sensors.is_empty(),
            "a rigid axis needs no accelerometer"
        );
    }

    fn machine_error(text: &str) -> String {
        MachineConfig::from_toml_str(text).unwrap_err().to_string()
    }

    #[test]
    fn machine_errors_name_the_axis_and_the_key() {
        let base = |y_drive: &str, y_sensors: &str| {
            format!(
                "{ETHERCAT}
[[axis]]
name = \"x\"
[axis.drive]
position = 0
[axis.sensors.ethercat.accelerometer]
position = 2
channel = 0
scale = 1e-3

[[axis]]
name = \"y\"
model = \"rigid\"
[axis.drive]
{y_drive}
{y_sensors}
[move.start]
x = 0.0
y = 0.0
"
            )
        };
        let e = machine_error(&base("position = 1\ncounts_per_metre = 0.0", ""));
        assert!(
            e.contains("`y`") && e.contains("`drive.counts_per_metre` = 0") && e.contains("> 0"),
            "{e}"
        );
        let e = machine_error(&base("", ""));
        assert!(
            e.contains("`y`") && e.contains("`drive.subdevice` = missing"),
            "{e}"
        );
        let e = machine_error(&base("position = 0", ""));
        assert!(
            e.contains("`y`") && e.contains("drive.position") && e.contains("axis `x`'s drive"),
            "{e}"
        );
        let e = machine_error(&base(
            "position = 1",
            "[axis.sensors.ethercat.laser]\nposition = 2\nchannel = 0\nscale = 1e-6",
        ));
        assert!(
            e.contains("`y`")
                && e.contains("sensors.ethercat.laser.channel")
                && e.contains("axis `x` reads channel 0"),
            "{e}"
        );
        // The same channel number on another terminal is another channel.
        MachineConfig::from_toml_str(&base(
            "position = 1",
            "[axis.sensors.ethercat.laser]\nposition = 3\nchannel = 0\nscale = 1e-6",
        ))
        .unwrap();
        // x under ethercat without its accelerometer.
        let text = format!(
            "{ETHERCAT}[[axis]]\nname = \"x\"\n[axis.drive]\nposition = 0\n[move.start]\nx = 0.0\n"
        );
        let e = machine_error(&text);
        assert!(
            e.contains("`x`") && e.contains("sensors.ethercat.accelerometer"),
            "{e}"
        );
    }

    #[test]
    fn each_keys_validation_error_names_it() {
        let drive = |keys: &str| format!("{ETHERCAT}{ACCEL}[drive]\n{keys}\n");
        refused(
            "[io]\nbackend = \"ethercat\"\n",
            "io.ethercat.interface",
            "given when io.backend",
        );
        for (name, limit) in [
            ("", "non-empty"),
            ("enp0s31f6-too-long", "at most 15 bytes"),
            ("eth/0", "without '/'"),
            ("eth 0", "whitespace"),
            ("eth:0", "':'"),
            ("..", "not . or .."),
        ] {
            refused(
                &format!("[io.ethercat]\ninterface = \"{name}\"\n"),
                "io.ethercat.interface",
                limit,
            );
        }
        refused(
            &format!("{ETHERCAT}{ACCEL}"),
            "drive.subdevice",
            "given (or drive.position)",
        );
        refused(&drive("subdevice = \"\""), "drive.subdevice", "non-empty");
        refused(
            &drive("subdevice = \"AKD\"\nposition = 0"),
            "drive.position",
            "one of them",
        );
        refused(
            &drive("position = 0\nforce_constant = 0.0"),
            "drive.force_constant",
            "> 0",
        );
        refused(
            &drive("position = 0\ncounts_per_metre = -1.0"),
            "drive.counts_per_metre",
            "> 0",
        );
        refused(
            &drive("position = 0\nrated_torque = nan"),
            "drive.rated_torque",
            "> 0",
        );
        refused(
            &drive("position = 0\nrated_torque = 5e6"),
            "drive.rated_torque",
            "u32 of mN*m",
        );
        // 10 kN at 1 N*m rated and 250 N per N*m is 40000 per mille.
        refused(
            &drive("position = 0\nrated_torque = 1.0"),
            "drive.rated_torque",
            "40000 per mille",
        );
        refused(
            &format!("{ETHERCAT}[drive]\nposition = 0\n"),
            "sensors.ethercat.accelerometer",
            "flexible axis",
        );
        let channel = |keys: &str| {
            format!("{ETHERCAT}[drive]\nposition = 0\n[sensors.ethercat.accelerometer]\n{keys}\n")
        };
        refused(
            &channel("channel = 0\nscale = 1.0"),
            "sensors.ethercat.accelerometer.subdevice",
            "given (or sensors.ethercat.accelerometer.position)",
        );
        refused(
            &channel("position = 1\nsubdevice = \"EL3102\"\nchannel = 0\nscale = 1.0"),
            "sensors.ethercat.accelerometer.position",
            "one of them",
        );
        refused(
            &channel("position = 1\nchannel = 0\nscale = 0.0"),
            "sensors.ethercat.accelerometer.scale",
            "not 0",
        );
        refused(
            &channel("position = 1\nchannel = 0\nscale = 1.0\noffset = inf"),
            "sensors.ethercat.accelerometer.offset",
            "finite",
        );
        refused(
            &format!(
                "{}[sensors.ethercat.laser]\nposition = 1\nchannel = 0\nscale = 1e-6\n",
                channel("position = 1\nchannel = 0\nscale = 1.0")
            ),
            "sensors.ethercat.laser.channel",
            "another channel than the accelerometer's",
        );
        refused(
            "[sensors.ethercat.laser]\nchannel = 0\nscale = 1e-6\n",
            "sensors.ethercat.laser.subdevice",
            "for a channel",
        );
    }

    #[test]
    fn values_given_are_checked_with_the_sim_backend_too() {
        refused(
            "[drive]\ncounts_per_metre = 0.0\n",
            "drive.counts_per_metre",
            "> 0",
        );
        refused(
            "[io.ethercat]\ninterface = \"a b\"\n",
            "io.ethercat.interface",
            "whitespace",
        );
        // An interface may be given with sim (ignored until the backend is switched).
        Config::from_toml_str("[io.ethercat]\ninterface = \"veth0\"\n")
            .unwrap()
            .validate()
            .unwrap();
    }

    #[test]
    fn parse_errors_name_the_key() {
        for (text, key) in [
            ("[io]\nbackend = \"can\"\n", "backend"),
            ("[io]\ncycle_us = 500\n", "cycle_us"),
            ("[drive]\ntorque_constant = 1.0\n", "torque_constant"),
            (
                "[sensors.ethercat.laser]\nposition = 1\nchannel = 0\n",
                "scale",
            ),
            (
                "[sensors.ethercat.laser]\nposition = 1\nscale = 1.0\n",
                "channel",
            ),
            ("[drive]\nposition = -1\n", "position"),
        ] {
            let e = Config::from_toml_str(text).unwrap_err().to_string();
            assert!(e.contains(key), "{text}: {e}");
        }
        let long = "a".repeat(65);
        let e = Config::from_toml_str(&format!("[drive]\nsubdevice = \"{long}\"\n"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("at most 64"), "{e}");
    }

    #[test]
    fn the_launch_files_load_unchanged_as_sim_runs() {
        for file in ["launch.toml", "robot.toml"] {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../launch")
                .join(file);
            let m = MachineConfig::load(&path).unwrap();
            assert_eq!(m.io.backend, IoBackend::Sim, "{file}");
            assert_eq!(m.io.axes.len(), m.machine.axes.len(), "{file}");
            assert!(m.io.axes.iter().all(|a| *a == AxisIo::default()), "{file}");
        }
    }

    #[test]
    fn the_backend_can_be_overridden_before_resolving() {
        let mut f = crate::machine_config::LaunchFile::from_toml_str(&format!(
            "{ACCEL}[drive]\nposition = 0\n"
        ))
        .unwrap();
        f.io_mut().backend = IoBackend::Ethercat;
        let e = f.resolve().unwrap_err().to_string();
        assert!(e.contains("io.ethercat.interface"), "{e}");
        f.io_mut().ethercat.interface = Some(Name::new("veth0").unwrap());
        assert_eq!(f.resolve().unwrap().io.interface(), Some("veth0"));
    }

    #[test]
    fn names_hold_64_bytes_and_read_back() {
        let n = Name::new(&"é".repeat(32)).unwrap();
        assert_eq!(n.as_str(), "é".repeat(32));
        assert_eq!(Name::new(&"x".repeat(65)).unwrap_err().len, 65);
        assert_eq!(format!("{:?}", Name::new("EK1100").unwrap()), "\"EK1100\"");
    }

    #[test]
    fn a_config_with_every_key_round_trips_through_toml() {
        let text = format!(
            "{ETHERCAT}[drive]\nposition = 4\nrated_torque = 12.5\n{ACCEL}\
             [sensors.ethercat.laser]\nsubdevice = \"ClipX\"\nchannel = 3\nscale = 2e-6\noffset = -0.1\n"
        );
        let c = Config::from_toml_str(&text).unwrap();
        c.validate().unwrap();
        let back = Config::from_toml_str(&c.to_toml_string()).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn the_virtual_bus_gives_every_axis_of_the_robot_a_drive_and_a_terminal() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../launch/robot.toml");
        let mut m = MachineConfig::load(&path).unwrap();
        m.io.backend = IoBackend::Ethercat;
        m.io.ethercat.interface = Some(Name::new("fx1m").unwrap());
        let centres: Vec<f64> = m.machine.path.target.clone();
        m.io.fill_virtual_bus(&centres);
        let n = m.machine.axes.len();
        let budgets =
            vec![crate::budget::BudgetLimits::from_margins(Some(2.7e-3), Some(13e-3), 2.0); n];
        let run = crate::run::RunDescription::new(&m, &budgets).unwrap();
        for (i, a) in run.io.axes.iter().enumerate() {
            assert_eq!(a.drive.position, Some(2 * i as u16));
            let accel = a.sensors.accelerometer.unwrap();
            let laser = a.sensors.laser.unwrap();
            assert_eq!((accel.position, accel.channel), (Some(2 * i as u16 + 1), 0));
            assert_eq!((laser.position, laser.channel), (Some(2 * i as u16 + 1), 1));
            assert_eq!(laser.offset, centres[i]);
            // Full scale of the i16 is +-50 g.
            assert!((accel.value(i16::MAX) - 490.0).abs() < 1e-9);
        }
    }
}
