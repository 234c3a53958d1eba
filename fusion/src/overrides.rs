//! The one way a JSON object overrides a configuration's defaults (`radio --config`, the fuse
//! configuration's `radio` section, `bench radio --param`, `fit --track-config`): the defaults
//! are serialised, the named fields replaced, and the result deserialised, so a field keeps its
//! default unless named, an unknown name is refused with the list of known ones, and a value of
//! the wrong type is refused by serde, both naming where the override came from.

use anyhow::{Context, bail};
use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::{Map, Value};

/// `base` with the fields of `overrides` replaced by name; `source` (a file, a flag, a config
/// section) names the overrides in every error.
pub fn with_overrides<T: Serialize + DeserializeOwned>(
    base: &T,
    overrides: &Map<String, Value>,
    source: &str,
) -> anyhow::Result<T> {
    let Value::Object(mut merged) =
        serde_json::to_value(base).with_context(|| format!("{source}: serialising defaults"))?
    else {
        bail!("internal: the defaults of {source} do not serialise to a JSON object");
    };
    for (k, v) in overrides {
        if !merged.contains_key(k) {
            bail!(
                "{source}: unknown parameter {k:?} (known: {})",
                merged.keys().cloned().collect::<Vec<_>>().join(", ")
            );
        }
        merged.insert(k.clone(), v.clone());
    }
    serde_json::from_value(Value::Object(merged))
        .with_context(|| format!("{source}: bad parameter value"))
}

#[cfg(test)]
mod tests {
    use super::with_overrides;

    #[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize)]
    struct P {
        a: f64,
        b: usize,
    }

    fn map(json: &str) -> serde_json::Map<String, serde_json::Value> {
        serde_json::from_str(json).unwrap()
    }

    #[test]
    fn named_fields_replace_the_rest_stays_and_bad_input_is_named() {
        let base = P { a: 1.5, b: 3 };
        let p = with_overrides(&base, &map(r#"{"b": 7}"#), "x.json").unwrap();
        assert_eq!(p, P { a: 1.5, b: 7 });
        let e = with_overrides(&base, &map(r#"{"c": 1}"#), "x.json").unwrap_err();
        let msg = format!("{e:#}");
        assert!(
            msg.contains("x.json") && msg.contains("\"c\"") && msg.contains("a, b"),
            "{msg}"
        );
        let e = with_overrides(&base, &map(r#"{"b": "seven"}"#), "--param").unwrap_err();
        assert!(
            format!("{e:#}").contains("--param: bad parameter value"),
            "{e:#}"
        );
    }
}
