//! One EtherCAT master session on a named interface, with `ethercrab`: bring the bus up,
//! assign every drive's process data by SDO, go to OP, then exchange the process image once
//! per call.
//!
//! Owns the bus and its PDU storage (one per session, leaked: a process opens one bus per run)
//! and the TX/RX thread. It must not know what the bytes of a SubDevice's process image mean:
//! that is the backend's, through `flexaxis-cia402`.

use ethercrab::subdevice_group::Op;
use ethercrab::{
    std::ethercat_now, MainDevice, MainDeviceConfig, PduStorage, SubDeviceGroup, Timeouts,
};
use flexaxis_cia402::objects::{SdoValue, SdoWrite};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Most SubDevices on one bus (a power of two, as ethercrab requires).
pub const MAX_SUBDEVICES: usize = 32;
/// Largest process image of the bus, bytes.
pub const MAX_PDI: usize = 1024;
const MAX_FRAMES: usize = 16;
const MAX_PDU_DATA: usize = PduStorage::element_size(1100);

type Storage = PduStorage<MAX_FRAMES, MAX_PDU_DATA>;
type Group = SubDeviceGroup<MAX_SUBDEVICES, MAX_PDI, ethercrab::DefaultLock, Op>;

/// Why the bus could not be brought up or exchanged with.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error("opening {interface}: {source} (a raw socket needs CAP_NET_RAW: run as root, or `setcap cap_net_raw+ep` the binary)")]
    Open {
        interface: String,
        source: std::io::Error,
    },
    #[error("bringing the bus on {interface} up ({step}): {source}")]
    Init {
        interface: String,
        step: &'static str,
        source: ethercrab::error::Error,
    },
    #[error("SubDevice {position} ({name}): {step}: {source}")]
    Configure {
        position: usize,
        name: String,
        step: String,
        source: ethercrab::error::Error,
    },
    #[error("process data exchange: {0}")]
    Exchange(ethercrab::error::Error),
}

/// What to configure on one SubDevice in PRE-OP, by its position on the bus (0 = first).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SubDeviceSetup {
    pub position: usize,
    /// SDO downloads, in order (e.g. modes of operation 0x6060 = 10, then
    /// `flexaxis_cia402::objects::PDO_CONFIGURATION`).
    pub writes: Vec<SdoWrite>,
    /// Objects read back by SDO after the writes (u32, e.g. rated torque 0x6076), reported in
    /// [`FoundSubDevice::read_back`].
    pub reads: Vec<(u16, u8)>,
}

/// The wire in memory: what the frames go through instead of a socket. It gets each frame
/// the master sends (a whole Ethernet frame) and returns the answer in place (`true`), or
/// `false` for no answer (a pulled cable, a lost frame). Tests and the in-process commissioning
/// put the virtual bus here.
pub type Wire = Box<dyn FnMut(&mut Vec<u8>) -> bool + Send>;

/// Where the frames go.
pub enum Transport {
    /// A raw socket on the session's interface (CAP_NET_RAW).
    RawSocket,
    /// A [`Wire`] in this process.
    InProcess(Wire),
}

impl std::fmt::Debug for Transport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Transport::RawSocket => "RawSocket",
            Transport::InProcess(_) => "InProcess",
        })
    }
}

/// The session's settings.
#[derive(Debug)]
pub struct SessionConfig {
    /// The interface (with [`Transport::InProcess`] only a name for messages).
    pub interface: String,
    pub transport: Transport,
    /// How long one exchange may take before it is a timeout.
    pub pdu_timeout: Duration,
    /// Resends of a PDU that timed out before the exchange fails.
    pub pdu_retries: usize,
    /// The sync-manager watchdog every SubDevice is given before OP (0x0400 divider for
    /// 100 us units, 0x0420 time): the drive's command watchdog. `None` leaves the
    /// SubDevices' defaults.
    pub watchdog: Option<Duration>,
    pub setups: Vec<SubDeviceSetup>,
}

/// One SubDevice as the master found it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FoundSubDevice {
    pub position: usize,
    pub name: String,
    pub vendor_id: u32,
    pub product_id: u32,
    pub configured_address: u16,
    pub inputs: usize,
    pub outputs: usize,
    /// (index, subindex, value) of the setup's SDO reads.
    pub read_back: Vec<(u16, u8, u32)>,
}

/// The outcome of one exchange.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Exchange {
    pub working_counter: u16,
    /// Send to answer, ns.
    pub round_trip_ns: u64,
}

/// An open bus in OP.
pub struct Session {
    main: Arc<MainDevice<'static>>,
    group: Group,
    txrx: Option<std::thread::JoinHandle<()>>,
    found: Vec<FoundSubDevice>,
    interface: String,
}

impl Session {
    /// Brings the bus on `cfg.interface` to OP: init (addresses, EEPROM, mailboxes), the
    /// setups' SDO writes and PDO assignments in PRE-OP, then SAFE-OP and OP. Blocks.
    pub fn open(mut cfg: SessionConfig) -> Result<Self, SessionError> {
        let storage: &'static Storage = Box::leak(Box::new(Storage::new()));
        let (tx, rx, pdu_loop) = storage.try_split().expect("a new storage splits");
        let open_err = |source| SessionError::Open {
            interface: cfg.interface.clone(),
            source,
        };
        let thread = std::thread::Builder::new().name("ethercat-txrx".into());
        let txrx = match std::mem::replace(&mut cfg.transport, Transport::RawSocket) {
            Transport::RawSocket => {
                let task = ethercrab::std::tx_rx_task(&cfg.interface, tx, rx).map_err(open_err)?;
                thread.spawn(move || {
                    let _ = futures_lite::future::block_on(task);
                })
            }
            Transport::InProcess(wire) => thread.spawn(move || in_process(tx, rx, wire)),
        }
        .map_err(open_err)?;
        let main = Arc::new(MainDevice::new(
            pdu_loop,
            Timeouts {
                pdu: cfg.pdu_timeout,
                state_transition: Duration::from_secs(5),
                mailbox_response: Duration::from_secs(1),
                ..Timeouts::default()
            },
            MainDeviceConfig {
                dc_static_sync_iterations: 0,
                retry_behaviour: if cfg.pdu_retries == 0 {
                    ethercrab::RetryBehaviour::None
                } else {
                    ethercrab::RetryBehaviour::Count(cfg.pdu_retries)
                },
            },
        ));
        let init = |step, source| SessionError::Init {
            interface: cfg.interface.clone(),
            step,
            source,
        };
        let group = futures_lite::future::block_on(
            main.init_single_group::<MAX_SUBDEVICES, MAX_PDI>(ethercat_now),
        )
        .map_err(|e| init("init", e))?;
        if let Some(w) = cfg.watchdog {
            // (divider + 2) * 40 ns = 100 us per watchdog count.
            let counts = (w.as_micros() / 100).clamp(1, u16::MAX as u128) as u16;
            for s in group.iter(&main) {
                futures_lite::future::block_on(async {
                    s.register_write(0x0400u16, 2498u16).await?;
                    s.register_write(0x0420u16, counts).await
                })
                .map_err(|e| init("setting the sync-manager watchdog", e))?;
            }
        }
        let mut read_back = Vec::new();
        for setup in &cfg.setups {
            let sub = group
                .subdevice(&main, setup.position)
                .map_err(|e| init("finding a configured SubDevice", e))?;
            let fail = |step: String, source| SessionError::Configure {
                position: setup.position,
                name: sub.name().to_string(),
                step,
                source,
            };
            let values = futures_lite::future::block_on(async {
                for w in &setup.writes {
                    let r = match w.value {
                        SdoValue::U8(v) => sub.sdo_write(w.index, w.subindex, v).await,
                        SdoValue::U16(v) => sub.sdo_write(w.index, w.subindex, v).await,
                        SdoValue::U32(v) => sub.sdo_write(w.index, w.subindex, v).await,
                    };
                    r.map_err(|e| {
                        fail(format!("SDO download {:#06x}:{}", w.index, w.subindex), e)
                    })?;
                }
                let mut values = Vec::new();
                for &(index, subindex) in &setup.reads {
                    let v: u32 = sub
                        .sdo_read(index, subindex)
                        .await
                        .map_err(|e| fail(format!("SDO upload {index:#06x}:{subindex}"), e))?;
                    values.push((index, subindex, v));
                }
                Ok::<_, SessionError>(values)
            })?;
            read_back.push((setup.position, values));
        }
        let group = futures_lite::future::block_on(group.into_op(&main))
            .map_err(|e| init("PRE-OP -> SAFE-OP -> OP", e))?;
        let found = group
            .iter(&main)
            .enumerate()
            .map(|(position, s)| {
                let io = s.io_raw();
                FoundSubDevice {
                    position,
                    name: s.name().to_string(),
                    vendor_id: s.identity().vendor_id,
                    product_id: s.identity().product_id,
                    configured_address: s.configured_address(),
                    inputs: io.inputs().len(),
                    outputs: io.outputs().len(),
                    read_back: read_back
                        .iter()
                        .find(|(p, _)| *p == position)
                        .map(|(_, v)| v.clone())
                        .unwrap_or_default(),
                }
            })
            .collect();
        Ok(Self {
            main,
            group,
            txrx: Some(txrx),
            found,
            interface: cfg.interface.clone(),
        })
    }

    /// Takes the bus back to INIT (every drive loses its outputs' validity and stops as its
    /// own watchdog says), then ends the TX/RX thread.
    pub fn close(self) -> Result<(), SessionError> {
        let Self {
            main,
            group,
            txrx,
            interface,
            ..
        } = self;
        let back = futures_lite::future::block_on(async {
            let g = group.into_safe_op(&main).await?;
            let g = g.into_pre_op(&main).await?;
            g.into_init(&main).await.map(|_| ())
        });
        if let Ok(main) = Arc::try_unwrap(main) {
            // SAFETY: every exchange has completed (none is in flight) and the group, the
            // only other holder of the storage, is gone.
            let _ = unsafe { main.release_all() };
            if let Some(t) = txrx {
                let _ = t.join();
            }
        }
        back.map_err(|source| SessionError::Init {
            interface,
            step: "OP -> INIT",
            source,
        })
    }

    pub fn interface(&self) -> &str {
        &self.interface
    }

    pub fn subdevices(&self) -> &[FoundSubDevice] {
        &self.found
    }

    /// Sends the outputs and receives the inputs of every SubDevice, once. Blocks up to the
    /// PDU timeout.
    pub fn exchange(&self) -> Result<Exchange, SessionError> {
        let start = Instant::now();
        let r = futures_lite::future::block_on(self.group.tx_rx(&self.main))
            .map_err(SessionError::Exchange)?;
        Ok(Exchange {
            working_counter: r.working_counter,
            round_trip_ns: start.elapsed().as_nanos() as u64,
        })
    }

    /// Copies SubDevice `position`'s inputs (as of the last exchange) into `out`; returns the
    /// number of bytes.
    pub fn read_inputs(&self, position: usize, out: &mut [u8]) -> usize {
        match self.group.subdevice(&self.main, position) {
            Ok(s) => {
                let io = s.io_raw();
                let n = io.inputs().len().min(out.len());
                out[..n].copy_from_slice(&io.inputs()[..n]);
                n
            }
            Err(_) => 0,
        }
    }

    /// Writes `data` into SubDevice `position`'s outputs, sent at the next exchange.
    pub fn write_outputs(&self, position: usize, data: &[u8]) {
        if let Ok(s) = self.group.subdevice(&self.main, position) {
            let mut io = s.io_raw_mut();
            let outputs = io.outputs();
            let n = outputs.len().min(data.len());
            outputs[..n].copy_from_slice(&data[..n]);
        }
    }
}

/// The TX/RX thread of [`Transport::InProcess`]: every frame the master queues goes through
/// the wire, its answer back to the master; sleeps until the master queues more.
fn in_process(
    mut tx: ethercrab::PduTx<'static>,
    mut rx: ethercrab::PduRx<'static>,
    mut wire: Wire,
) {
    struct Unpark(std::thread::Thread);
    impl std::task::Wake for Unpark {
        fn wake(self: Arc<Self>) {
            self.0.unpark();
        }
    }
    let waker = std::task::Waker::from(Arc::new(Unpark(std::thread::current())));
    let mut frame = Vec::with_capacity(1514);
    loop {
        tx.replace_waker(&waker);
        if tx.should_exit() {
            let _ = (tx.release(), rx.release());
            return;
        }
        while let Some(f) = tx.next_sendable_frame() {
            frame.clear();
            let sent = f.send_blocking(|data| {
                frame.extend_from_slice(data);
                Ok(data.len())
            });
            if sent.is_ok() && wire(&mut frame) {
                let _ = rx.receive_frame(&frame);
            }
        }
        std::thread::park_timeout(Duration::from_millis(10));
    }
}
