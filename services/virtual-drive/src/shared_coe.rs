//! The CoE server of one emulated SubDevice, shared between the ESC's mailbox and the device
//! model behind it.
//!
//! Owns the seam: the ESC hands mailboxes and AL state changes to the server through
//! [`SharedCoe`], and asks it for the process data the master's PDO assignment gives; the
//! device model reads and writes the same dictionary between frames; and the SubDevice built
//! from an SII image with such a server behind its mailbox. It must not decide what an object
//! means (the models do).

use std::sync::{Arc, Mutex, MutexGuard};

use flexaxis_esc::coe::{CoeServer, ObjectDictionary, PdoDirection};
use flexaxis_esc::sii::{self, SiiImage, MAILBOX_SIZE};
use flexaxis_esc::{
    AlState, DescriptionError, EscDescription, MailboxHandler, ProcessDataDirection, ProcessDataSm,
    SubDevice,
};

/// The sync manager of the RxPDO (outputs) in every SII this crate serves.
pub const OUTPUTS_SM: u8 = 2;
/// The sync manager of the TxPDO (inputs).
pub const INPUTS_SM: u8 = 3;

/// A CoE server both the ESC and the device model hold.
#[derive(Debug, Clone)]
pub struct SharedCoe(Arc<Mutex<CoeServer>>);

impl SharedCoe {
    /// A server for `dictionary` behind mailboxes of `mailbox_size` bytes each way.
    pub fn new(dictionary: ObjectDictionary, mailbox_size: u16) -> Self {
        Self(Arc::new(Mutex::new(CoeServer::new(
            dictionary,
            mailbox_size,
            mailbox_size,
        ))))
    }

    /// A server with the generated SIIs' mailbox size.
    pub fn generated(dictionary: ObjectDictionary) -> Self {
        Self::new(dictionary, MAILBOX_SIZE)
    }

    /// The server, locked. A panic while it was held poisons it; the data is still the
    /// dictionary's, so the lock is taken anyway.
    pub fn lock(&self) -> MutexGuard<'_, CoeServer> {
        self.0
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// The mailbox handler to give the SubDevice.
    pub fn handler(&self) -> Box<dyn MailboxHandler + Send> {
        Box::new(self.clone())
    }
}

impl MailboxHandler for SharedCoe {
    fn on_mailbox(&mut self, request: &[u8]) -> Vec<Vec<u8>> {
        self.lock().on_mailbox(request)
    }

    fn on_al_state(&mut self, state: AlState) {
        self.lock().set_al_state(state);
    }

    /// SM2 and SM3 as the current assignment and mappings give them; `None` (the ESC then
    /// checks its description's) when a mapping names objects the dictionary lacks.
    fn process_data(&self) -> Option<Vec<ProcessDataSm>> {
        let server = self.lock();
        let length = |direction| {
            let layout = server.dictionary().process_data_layout(direction).ok()?;
            u16::try_from(layout.byte_length()).ok()
        };
        Some(vec![
            ProcessDataSm {
                sm: OUTPUTS_SM,
                direction: ProcessDataDirection::Outputs,
                length: length(PdoDirection::Rx)?,
            },
            ProcessDataSm {
                sm: INPUTS_SM,
                direction: ProcessDataDirection::Inputs,
                length: length(PdoDirection::Tx)?,
            },
        ])
    }
}

/// Why an emulated SubDevice could not be built.
#[derive(Debug, thiserror::Error)]
pub enum DeviceBuildError {
    #[error("generating the SII image of {device}: {source}")]
    Sii {
        device: &'static str,
        source: sii::SiiGenerateError,
    },
    #[error("the ESC of {device}: {source}")]
    Esc {
        device: &'static str,
        source: DescriptionError,
    },
    #[error("{device}: object {index:#06x}:{subindex}: {source}")]
    Object {
        device: &'static str,
        index: u16,
        subindex: u8,
        source: flexaxis_esc::coe::ObjectError,
    },
}

/// A SubDevice in INIT with the image of `description` (generated) and `dictionary` behind
/// its mailbox; no process data in its ESC description: the dictionary's assignment decides.
pub fn generated_subdevice(
    device: &'static str,
    description: &sii::DeviceDescription,
    dictionary: ObjectDictionary,
) -> Result<(SubDevice, SharedCoe), DeviceBuildError> {
    let image = SiiImage::generate(description)
        .map_err(|source| DeviceBuildError::Sii { device, source })?;
    subdevice_with_coe(device, &image, dictionary, MAILBOX_SIZE)
}

/// A SubDevice in INIT with `image` and `dictionary` behind mailboxes of `mailbox_size` bytes
/// (the image's standard mailbox).
pub fn subdevice_with_coe(
    device: &'static str,
    image: &SiiImage,
    dictionary: ObjectDictionary,
    mailbox_size: u16,
) -> Result<(SubDevice, SharedCoe), DeviceBuildError> {
    let coe = SharedCoe::new(dictionary, mailbox_size);
    let subdevice = SubDevice::new(image, EscDescription::default())
        .map_err(|source| DeviceBuildError::Esc { device, source })?
        .with_mailbox_handler(coe.handler());
    Ok((subdevice, coe))
}
