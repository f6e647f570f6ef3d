//! Where the EtherCAT reference data of real hardware is (captures and SII images, see
//! `../shared/ethercat/README.md`), for the tests that check the emulation against it.

use std::path::PathBuf;

/// `$FLEXAXIS_ETHERCAT_DATA` if set, else `shared/ethercat` beside the workspace (the
/// workplace's layout: `<workspace>/../shared/ethercat`), else `/work/shared/ethercat`; the
/// first that exists (the last candidate if none does, so a missing file is named).
pub fn data_dir() -> PathBuf {
    let candidates = [
        std::env::var_os("FLEXAXIS_ETHERCAT_DATA").map(PathBuf::from),
        Some(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/ethercat")),
        Some(PathBuf::from("/work/shared/ethercat")),
    ];
    let candidates: Vec<PathBuf> = candidates.into_iter().flatten().collect();
    candidates
        .iter()
        .find(|p| p.is_dir())
        .cloned()
        .unwrap_or_else(|| candidates[candidates.len() - 1].clone())
}

/// The captures folder.
pub fn captures() -> PathBuf {
    data_dir().join("captures")
}

/// The SII images folder.
pub fn eeproms() -> PathBuf {
    data_dir().join("eeprom")
}
