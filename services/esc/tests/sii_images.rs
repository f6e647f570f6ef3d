//! The SII image against real devices' EEPROM dumps and against its own generator.

use flexaxis_esc::sii::*;
use proptest::prelude::*;

fn real_image(file: &str) -> SiiImage {
    let contents = std::fs::read(flexaxis_esc::reference::eeproms().join(file))
        .expect("reference EEPROM dump");
    SiiImage::from_dump(&contents).expect("a dump")
}

struct Known {
    file: &'static str,
    vendor_id: u32,
    product_code: u32,
    revision: u32,
    checksum: u8,
    name: &'static str,
}

const KNOWN: &[Known] = &[
    Known {
        file: "ek1100.hex",
        vendor_id: 0x2,
        product_code: 0x044c_2c52,
        revision: 0x0012_0000,
        checksum: 0x46,
        name: "EK1100 EtherCAT-Koppler (2A E-Bus)",
    },
    Known {
        file: "ek1100-eeprom-dump.bin",
        vendor_id: 0x2,
        product_code: 0x044c_2c52,
        revision: 0x0012_0000,
        checksum: 0x46,
        name: "EK1100 EtherCAT-Koppler (2A E-Bus)",
    },
    Known {
        file: "el2004-eeprom-dump.bin",
        vendor_id: 0x2,
        product_code: 0x07d4_3052,
        revision: 0x0010_0000,
        checksum: 0xd8,
        name: "EL2004 4K. Dig. Ausgang 24V, 0.5A",
    },
    Known {
        file: "el2262.bin",
        vendor_id: 0x2,
        product_code: 0x08d6_3052,
        revision: 0x0003_0000,
        checksum: 0x2b,
        name: "EL2262 2K. Dig. Ausgang 24V, 1\u{fffd}s, DC Oversample",
    },
    Known {
        file: "el2828.hex",
        vendor_id: 0x2,
        product_code: 0x0b0c_3052,
        revision: 0x0011_0000,
        checksum: 0xe2,
        name: "EL2828 8K. Dig. Ausgang 24V, 2A",
    },
    Known {
        file: "el2889.hex",
        vendor_id: 0x2,
        product_code: 0x0b49_3052,
        revision: 0x0011_0000,
        checksum: 0xe2,
        name: "EL2889 16K. Dig. Ausgang 24V, 0.5A, negativ",
    },
    Known {
        file: "akd.hex",
        vendor_id: 0x6a,
        product_code: 0x0041_4b44,
        revision: 0x2,
        checksum: 0x10,
        name: "AKD EtherCAT Drive (CoE)",
    },
    Known {
        file: "hbm_clipx_eeprom_dump.bin",
        vendor_id: 0x11d,
        product_code: 0x0f01,
        revision: 0x1,
        checksum: 0xb7,
        name: "ClipX",
    },
];

#[test]
fn every_well_formed_reference_image_parses_with_its_known_identity_and_name() {
    for known in KNOWN {
        let image = real_image(known.file);
        let description = image
            .parse()
            .unwrap_or_else(|e| panic!("{}: {e}", known.file));
        let identity = &description.identity;
        assert_eq!(
            (identity.vendor_id, identity.product_code, identity.revision),
            (known.vendor_id, known.product_code, known.revision),
            "{}",
            known.file
        );
        assert_eq!(description.name(), Some(known.name), "{}", known.file);
        assert_eq!(image.stored_checksum(), known.checksum, "{}", known.file);
    }
}

#[test]
fn the_checksum_of_every_reference_image_verifies() {
    let mut files: Vec<_> = std::fs::read_dir(flexaxis_esc::reference::eeproms())
        .expect("reference EEPROM directory")
        .map(|e| {
            e.expect("directory entry")
                .file_name()
                .into_string()
                .expect("UTF-8 name")
        })
        .collect();
    files.sort();
    assert_eq!(files.len(), 9, "{files:?}");
    for file in files {
        let image = real_image(&file);
        assert!(
            image.checksum_matches(),
            "{file}: stored {:#04x}, computed {:#04x}",
            image.stored_checksum(),
            image.computed_checksum()
        );
    }
}

#[test]
fn crc8_has_the_check_value_of_its_algorithm() {
    // CRC-8, poly 0x07, init 0xFF, not reflected, no final xor, over "123456789" (ethercrab's
    // algorithm table says 0x80, but that field is never checked; every real image agrees here).
    assert_eq!(crc8(b"123456789"), 0xFB);
    assert_eq!(
        crc8(&[0x00, 0x0D, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]),
        0x46
    );
}

#[test]
fn the_akd_image_describes_a_coe_servo_drive_with_1_kib_mailboxes() {
    let description = real_image("akd.hex").parse().expect("AKD image");
    let identity = &description.identity;
    assert_eq!(identity.serial, 0x9983_0093);
    assert_eq!(identity.pdi_control, 0x0009);
    assert_eq!(identity.eeprom_size_bytes(), 2048);
    let mailbox = MailboxArea {
        receive_offset: 0x1800,
        receive_size: 0x400,
        send_offset: 0x1C00,
        send_size: 0x400,
    };
    assert_eq!(
        (identity.standard_mailbox, identity.bootstrap_mailbox),
        (mailbox, mailbox)
    );
    assert_eq!(identity.mailbox_protocols, MailboxProtocols(0x000E));
    assert!(identity.mailbox_protocols.contains(MailboxProtocols::COE));
    assert!(identity.mailbox_protocols.contains(MailboxProtocols::FOE));
    assert!(!identity.mailbox_protocols.contains(MailboxProtocols::SOE));

    let general = description.general.as_ref().expect("general category");
    assert_eq!(general.coe_details, CoeDetails(0x0D));
    assert!(general
        .coe_details
        .contains(CoeDetails::SDO | CoeDetails::PDO_ASSIGN | CoeDetails::PDO_CONFIG));
    assert!(!general.coe_details.contains(CoeDetails::SDO_INFO));
    assert!(!general.coe_details.contains(CoeDetails::COMPLETE_ACCESS));
    assert!(general.foe_enabled() && general.eoe_enabled());
    assert_eq!(general.ds402_channels, 1);
    assert_eq!(description.string(general.group_index), Some("Drive"));

    assert_eq!(
        description.fmmus,
        [
            FmmuUsage::Outputs,
            FmmuUsage::Inputs,
            FmmuUsage::SyncManagerStatus
        ]
    );
    let sm_summary: Vec<_> = description
        .sync_managers
        .iter()
        .map(|sm| {
            (
                sm.start_address,
                sm.length,
                sm.control,
                sm.enable,
                sm.sm_type,
            )
        })
        .collect();
    assert_eq!(
        sm_summary,
        [
            (0x1800, 0x400, 0x26, 1, SyncManagerType::MailboxOut),
            (0x1C00, 0x400, 0x22, 1, SyncManagerType::MailboxIn),
            (0x1100, 0, 0x24, 1, SyncManagerType::ProcessDataOut),
            (0x1140, 0, 0x20, 1, SyncManagerType::ProcessDataIn),
        ]
    );

    assert_eq!(description.tx_pdos.len(), 12);
    assert_eq!(description.rx_pdos.len(), 12);
    let tx_1a00 = &description.tx_pdos[0];
    assert_eq!((tx_1a00.index, tx_1a00.sync_manager), (0x1A00, 0xFF));
    assert_eq!(tx_1a00.entries[0].index, 0x6041);
    assert_eq!(
        description.string(tx_1a00.entries[0].name_index),
        Some("Statusword")
    );
    assert_eq!(
        (tx_1a00.entries[0].data_type, tx_1a00.entries[0].bit_length),
        (0x06, 16)
    );
    let assigned_tx: Vec<_> = description
        .tx_pdos
        .iter()
        .filter(|p| p.sync_manager == 3)
        .map(|p| (p.index, p.bit_length()))
        .collect();
    assert_eq!(assigned_tx, [(0x1B01, 48)]);
    let assigned_rx: Vec<_> = description
        .rx_pdos
        .iter()
        .filter(|p| p.sync_manager == 2)
        .map(|p| (p.index, p.bit_length()))
        .collect();
    assert_eq!(assigned_rx, [(0x1701, 48)]);
    let controlword = &description.rx_pdos[0].entries[0];
    assert_eq!(
        (
            controlword.index,
            controlword.subindex,
            controlword.bit_length
        ),
        (0x6040, 0, 16)
    );
    assert_eq!(
        description.string(controlword.name_index),
        Some("Controlword")
    );

    assert_eq!(
        description.distributed_clock.as_ref().map(Vec::len),
        Some(24)
    );
    let other: Vec<_> = description
        .other_categories
        .iter()
        .map(|c| (c.category_type, c.words.len()))
        .collect();
    assert_eq!(other, [(0x0800, 10), (0x0801, 6), (43, 1)]);
}

#[test]
fn the_hand_edited_akd_image_reads_its_nul_terminated_strings_and_reports_its_shifted_categories() {
    // ethercrab's test image: strings 4 and 10 cut short with NULs inside a category whose
    // length word was left as it was, so everything after it sits 12 bytes early.
    let image = real_image("akd_null_strings.hex");
    assert_eq!(image.words().len(), 2036 / 2);
    assert!(image.checksum_matches());
    assert_eq!(
        image.identity().expect("identity").product_code,
        0x0041_4b44
    );
    assert_eq!(
        image.parse(),
        Err(SiiError::CategoryOverrun {
            category_type: 0x0100,
            word: 0x0145,
            len_words: 0x0500,
            image_words: 0x03FA
        })
    );

    let mut words = image.words().to_vec();
    let strings_at = 0x0054;
    assert_eq!(words[strings_at], 10);
    words.truncate(strings_at + 2 + usize::from(words[strings_at + 1]));
    words.push(0xFFFF);
    let strings = SiiImage::from_words(words)
        .parse()
        .expect("identity and strings")
        .strings;
    assert_eq!(strings[3], "AKD EtherCA");
    assert_eq!(strings[9], "Statu");
    assert_eq!(strings[10], "Position actual internal value");
}

#[test]
fn the_ek1100_has_no_mailbox_and_no_process_data() {
    let description = real_image("ek1100.hex").parse().expect("EK1100 image");
    assert_eq!(
        description.identity.standard_mailbox,
        MailboxArea::default()
    );
    assert_eq!(description.identity.mailbox_protocols, MailboxProtocols(0));
    assert!(description.sync_managers.is_empty() && description.fmmus.is_empty());
    assert_eq!(
        description.strings,
        [
            "EK1100",
            "SystemBk",
            "System Koppler",
            "EK1100 EtherCAT-Koppler (2A E-Bus)"
        ]
    );
    assert_eq!(
        description.general.expect("general").current_on_ebus_ma,
        -2000
    );
}

#[test]
fn the_el2262_carries_a_dc_category_and_pdos_on_two_sync_managers() {
    let description = real_image("el2262.bin").parse().expect("EL2262 image");
    assert_eq!(
        description.distributed_clock.as_ref().map(Vec::len),
        Some(48)
    );
    assert_eq!(
        description.fmmus,
        [FmmuUsage::Outputs, FmmuUsage::Outputs, FmmuUsage::Inputs]
    );
    assert_eq!(
        description
            .rx_pdos
            .iter()
            .filter(|p| p.sync_manager == 1)
            .count(),
        10
    );
    assert_eq!(description.tx_pdos.len(), 1);
}

#[test]
fn hex_text_dumps_read_as_the_bytes_they_spell() {
    let raw = std::fs::read(flexaxis_esc::reference::eeproms().join("el2004-eeprom-dump.bin"))
        .expect("dump");
    let text: String = raw
        .chunks(16)
        .map(|line| line.iter().map(|b| format!("{b:02x} ")).collect::<String>() + "\n")
        .collect();
    assert_eq!(
        SiiImage::from_dump(text.as_bytes()),
        Ok(SiiImage::from_bytes(&raw))
    );
    assert_eq!(
        SiiImage::from_dump(b"0x09, 0x00 0A"),
        Ok(SiiImage::from_words(vec![0x0009, 0xFF0A]))
    );
    assert_eq!(
        SiiImage::from_dump(b"09 0"),
        Err(SiiError::HexOddDigits { digits: 3 })
    );
    assert_eq!(SiiImage::from_bytes(&raw).to_bytes(), raw);
}

#[test]
fn an_image_shorter_than_the_identity_area_is_an_error() {
    let image = SiiImage::from_words(vec![0; 0x20]);
    assert_eq!(
        image.parse(),
        Err(SiiError::TooShortForIdentity {
            words: 0x20,
            needed: 0x40
        })
    );
}

#[test]
fn a_pdo_category_cut_inside_an_entry_is_an_error() {
    let mut words = SiiImage::generate(&DeviceDescription::flexaxis_servo_drive())
        .expect("image")
        .words()
        .to_vec();
    let tx_at = (0x40..words.len())
        .find(|&a| words[a] == 50)
        .expect("TxPDO category");
    words[tx_at + 1] = 8; // header and one and a half entries, where seven are declared
    words.truncate(tx_at + 2 + 8);
    words.push(0xFFFF);
    let error = SiiImage::from_words(words).parse().expect_err("cut PDO");
    assert!(
        matches!(
            error,
            SiiError::CategoryTooShort {
                category: "TxPDO",
                field: "PDO entry",
                needed: 24,
                len: 16,
                ..
            }
        ),
        "{error}"
    );
}

#[test]
fn more_than_255_strings_cannot_be_generated() {
    let description = DeviceDescription {
        strings: vec!["x".into(); 256],
        ..Default::default()
    };
    assert_eq!(
        SiiImage::generate(&description),
        Err(SiiGenerateError::TooMany {
            field: "strings",
            value: 256,
            max: 255
        })
    );
}

#[test]
fn the_flexaxis_servo_drive_image_is_a_cst_drive_with_word_aligned_process_data() {
    let description = DeviceDescription::flexaxis_servo_drive();
    let image = SiiImage::generate(&description).expect("servo image");
    assert!(image.checksum_matches());
    assert_eq!(image.words().len(), 1024);
    assert_eq!(image.parse().as_ref(), Ok(&description));
    assert_eq!(image.word(0x08), (FLEXAXIS_VENDOR_ID & 0xFFFF) as u16);
    assert_eq!(image.word(0x0A), 0x0402);
    assert_eq!(image.word(0x1C), 0x0004);
    assert_eq!(image.station_alias(), 0);
    assert_eq!(
        description.name(),
        Some("flexaxis servo drive CST/CSP (CoE)")
    );

    let lengths: Vec<_> = description
        .sync_managers
        .iter()
        .map(|sm| (sm.start_address, sm.length, sm.sm_type))
        .collect();
    assert_eq!(
        lengths,
        [
            (0x1000, 128, SyncManagerType::MailboxOut),
            (0x1080, 128, SyncManagerType::MailboxIn),
            (0x1100, 6, SyncManagerType::ProcessDataOut),
            (0x1180, 16, SyncManagerType::ProcessDataIn),
        ]
    );
    let rx: Vec<_> = description.rx_pdos[0]
        .entries
        .iter()
        .map(|e| (e.index, e.bit_length))
        .collect();
    assert_eq!(rx, [(0x6040, 16), (0x6060, 8), (0, 8), (0x6071, 16)]);
    let tx: Vec<_> = description.tx_pdos[0]
        .entries
        .iter()
        .map(|e| (e.index, e.bit_length))
        .collect();
    assert_eq!(
        tx,
        [
            (0x6041, 16),
            (0x6061, 8),
            (0, 8),
            (0x6064, 32),
            (0x606C, 32),
            (0x6077, 16),
            (0x603F, 16)
        ]
    );
    let general = description.general.as_ref().expect("general");
    assert!(general
        .coe_details
        .contains(CoeDetails::SDO | CoeDetails::COMPLETE_ACCESS));
    // ethercrab rejects flag bits it does not know; these are all within its sets.
    assert_eq!(general.coe_details.0 & !0x3F, 0);
    assert_eq!(general.flags & !0x1F, 0);
    assert!(description
        .sync_managers
        .iter()
        .all(|sm| sm.enable & !0x0F == 0));
}

#[test]
fn the_flexaxis_analog_terminal_image_has_two_inputs_channels_and_no_outputs() {
    let description = DeviceDescription::flexaxis_analog_terminal();
    let image = SiiImage::generate(&description).expect("terminal image");
    assert!(image.checksum_matches());
    assert_eq!(image.parse().as_ref(), Ok(&description));
    assert_eq!(description.identity.vendor_id, FLEXAXIS_VENDOR_ID);
    assert_eq!(
        description.identity.product_code,
        FLEXAXIS_ANALOG_PRODUCT_CODE
    );
    assert!(description.rx_pdos.is_empty());
    let tx: Vec<_> = description
        .tx_pdos
        .iter()
        .map(|p| {
            (
                p.index,
                p.sync_manager,
                p.entries
                    .iter()
                    .map(|e| (e.index, e.subindex, e.bit_length))
                    .collect::<Vec<_>>(),
            )
        })
        .collect();
    assert_eq!(
        tx,
        [
            (0x1A00, 3, vec![(0x6000, 1, 16), (0x6000, 2, 16)]),
            (0x1A01, 3, vec![(0x6010, 1, 16), (0x6010, 2, 16)])
        ]
    );
    assert_eq!(
        (
            description.sync_managers[2].length,
            description.sync_managers[2].enable
        ),
        (0, 0)
    );
    assert_eq!(description.sync_managers[3].length, 8);
}

fn mailbox_area() -> impl Strategy<Value = MailboxArea> {
    any::<[u16; 4]>().prop_map(|[a, b, c, d]| MailboxArea {
        receive_offset: a,
        receive_size: b,
        send_offset: c,
        send_size: d,
    })
}

fn identity() -> impl Strategy<Value = Identity> {
    (
        any::<[u16; 5]>(),
        any::<[u32; 4]>(),
        mailbox_area(),
        mailbox_area(),
        any::<u16>(),
        0u16..0x40,
        any::<u16>(),
    )
        .prop_map(
            |(
                head,
                [vendor_id, product_code, revision, serial],
                bootstrap_mailbox,
                standard_mailbox,
                protocols,
                eeprom_size,
                version,
            )| Identity {
                pdi_control: head[0],
                pdi_configuration: head[1],
                sync_impulse_length: head[2],
                pdi_configuration_2: head[3],
                station_alias: head[4],
                vendor_id,
                product_code,
                revision,
                serial,
                bootstrap_mailbox,
                standard_mailbox,
                mailbox_protocols: MailboxProtocols(protocols),
                eeprom_size,
                version,
            },
        )
}

fn general() -> impl Strategy<Value = General> {
    (any::<[u8; 11]>(), any::<i16>(), any::<u16>(), any::<u16>()).prop_map(
        |(b, current_on_ebus_ma, physical_ports, physical_memory_address)| General {
            group_index: b[0],
            image_index: b[1],
            order_index: b[2],
            name_index: b[3],
            coe_details: CoeDetails(b[4]),
            foe_details: b[5],
            eoe_details: b[6],
            soe_channels: b[7],
            ds402_channels: b[8],
            sysman_class: b[9],
            flags: b[10],
            current_on_ebus_ma,
            physical_ports,
            physical_memory_address,
        },
    )
}

fn fmmu_usage() -> impl Strategy<Value = FmmuUsage> {
    prop_oneof![
        Just(FmmuUsage::Unused),
        Just(FmmuUsage::Outputs),
        Just(FmmuUsage::Inputs),
        Just(FmmuUsage::SyncManagerStatus),
        (4u8..0xFF).prop_map(FmmuUsage::Reserved),
    ]
}

fn sync_manager() -> impl Strategy<Value = SyncManagerEntry> {
    let sm_type = prop_oneof![
        Just(SyncManagerType::Unused),
        Just(SyncManagerType::MailboxOut),
        Just(SyncManagerType::MailboxIn),
        Just(SyncManagerType::ProcessDataOut),
        Just(SyncManagerType::ProcessDataIn),
        (5u8..=0xFF).prop_map(SyncManagerType::Other),
    ];
    (
        any::<u16>(),
        any::<u16>(),
        any::<u8>(),
        any::<u8>(),
        sm_type,
    )
        .prop_map(
            |(start_address, length, control, enable, sm_type)| SyncManagerEntry {
                start_address,
                length,
                control,
                enable,
                sm_type,
            },
        )
}

fn pdo() -> impl Strategy<Value = Pdo> {
    let entry =
        (any::<u16>(), any::<[u8; 5]>(), any::<u16>()).prop_map(|(index, b, flags)| PdoEntry {
            index,
            subindex: b[0],
            name_index: b[1],
            data_type: b[2],
            bit_length: b[3],
            flags,
        });
    (
        any::<u16>(),
        any::<[u8; 3]>(),
        any::<u16>(),
        prop::collection::vec(entry, 0..6),
    )
        .prop_map(|(index, b, flags, entries)| Pdo {
            index,
            sync_manager: b[0],
            dc_sync: b[1],
            name_index: b[2],
            flags,
            entries,
        })
}

fn raw_category() -> impl Strategy<Value = RawCategory> {
    let category_type = any::<u16>()
        .prop_filter("a category the parser types, or the end marker", |t| {
            ![10, 30, 40, 41, 50, 51, 60, 0xFFFF].contains(t)
        });
    (category_type, prop::collection::vec(any::<u16>(), 0..8)).prop_map(|(category_type, words)| {
        RawCategory {
            category_type,
            words,
        }
    })
}

fn description() -> impl Strategy<Value = DeviceDescription> {
    (
        identity(),
        prop::collection::vec("[ -~]{0,40}", 0..8),
        prop::option::of(general()),
        prop::collection::vec(fmmu_usage(), 0..5),
        prop::collection::vec(sync_manager(), 0..6),
        prop::collection::vec(pdo(), 0..4),
        prop::collection::vec(pdo(), 0..4),
        prop::option::of(prop::collection::vec(any::<u16>(), 0..12)),
        prop::collection::vec(raw_category(), 0..3),
    )
        .prop_map(
            |(
                identity,
                strings,
                general,
                fmmus,
                sync_managers,
                tx_pdos,
                rx_pdos,
                distributed_clock,
                other_categories,
            )| DeviceDescription {
                identity,
                strings,
                general,
                fmmus,
                sync_managers,
                tx_pdos,
                rx_pdos,
                distributed_clock,
                other_categories,
            },
        )
}

proptest! {
    #[test]
    fn parsing_a_generated_image_gives_back_its_description(description in description()) {
        let image = SiiImage::generate(&description).expect("within the fields' limits");
        prop_assert!(image.checksum_matches());
        prop_assert_eq!(image.station_alias(), description.identity.station_alias);
        prop_assert_eq!(image.parse(), Ok(description));
    }
}
