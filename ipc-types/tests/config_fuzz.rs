//! Configuration parsing and validation on arbitrary input: never a panic, and every refusal
//! names what it refused.

use ipc_types::{Config, ConfigError};
use proptest::prelude::*;

const KEYS: [(&str, &str); 12] = [
    ("plant", "m1"),
    ("plant", "m2"),
    ("plant", "k0"),
    ("plant", "stiffness_slope"),
    ("plant", "force_limit"),
    ("sensors", "velocity_cutoff_hz"),
    ("controller", "rate_hz"),
    ("controller", "k2"),
    ("move", "target"),
    ("move", "j_max"),
    ("runtime", "watchdog_ms"),
    ("budget", "safety_factor"),
];

fn value() -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<f64>(),
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(-0.0),
        -1e6..1e6f64,
    ]
}

fn toml_float(v: f64) -> String {
    if v.is_nan() {
        "nan".into()
    } else if v.is_infinite() {
        if v > 0.0 {
            "inf".into()
        } else {
            "-inf".into()
        }
    } else {
        format!("{v:?}")
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn arbitrary_text_never_panics(text in ".{0,400}") {
        let _ = Config::from_toml_str(&text).map(|c| c.validate());
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        let text = String::from_utf8_lossy(&bytes);
        let _ = Config::from_toml_str(&text).map(|c| c.validate());
    }

    #[test]
    fn any_value_is_accepted_or_refused_by_name(k in 0..KEYS.len(), v in value()) {
        let (section, key) = KEYS[k];
        let text = format!("[{section}]\n{key} = {}\n", toml_float(v));
        match Config::from_toml_str(&text) {
            Err(ConfigError::Parse { message }) => prop_assert!(!message.is_empty()),
            Err(e) => prop_assert!(false, "unexpected {e:?}"),
            Ok(cfg) => match cfg.validate() {
                Ok(()) => prop_assert!(v.is_finite()),
                Err(ConfigError::OutOfRange { key: named, .. }) => {
                    // The refused key is the one changed, or one whose limit depends on it.
                    prop_assert!(!named.is_empty());
                }
                Err(e) => prop_assert!(false, "unexpected {e:?}"),
            },
        }
    }
}
