//! Flattening JSON messages into named scalar fields, for CSV export and plots.
//!
//! Field names follow Foxglove's message-path style: object members joined with `.`, array
//! elements as `[i]` — e.g. `requested_kpa[0]`, `metrics.train_rmse`, `x`.

use crate::float;
use serde_json::Value;

/// Append the scalar leaves of `v` under `prefix` to `out`, in document order.
pub fn flatten(prefix: &str, v: &Value, out: &mut Vec<(String, Value)>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                let name = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&name, x, out);
            }
        }
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                flatten(&format!("{prefix}[{i}]"), x, out);
            }
        }
        scalar => out.push((prefix.to_owned(), scalar.clone())),
    }
}

/// The numeric value of a leaf: numbers, the non-finite strings of [`crate::float`], booleans
/// (1/0); `None` for anything else.
pub fn numeric(v: &Value) -> Option<f64> {
    match v {
        Value::Number(n) => n.as_f64(),
        Value::String(s) => float::parse_non_finite(s),
        Value::Bool(b) => Some(if *b { 1.0 } else { 0.0 }),
        _ => None,
    }
}

/// A leaf as one CSV field (RFC 4180 quoting where needed; strings unquoted when safe, so the
/// non-finite markers read as `NaN`, `Infinity`, `-Infinity`).
pub fn csv_field(v: &Value) -> String {
    let text = match v {
        Value::Null => String::new(),
        Value::String(s) => s.clone(),
        other => other.to_string(),
    };
    if text.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text
    }
}

/// Whether column `column` is selected by the field path `path`: equal, or an element/member
/// below it (`requested_kpa` selects `requested_kpa[0]`…; `metrics` selects `metrics.loss`).
/// `a.0` is accepted for `a[0]`.
pub fn selects(path: &str, column: &str) -> bool {
    let path = normalise_path(path);
    column == path
        || column
            .strip_prefix(path.as_str())
            .is_some_and(|rest| rest.starts_with('[') || rest.starts_with('.'))
}

/// Rewrite `.N` segments (all digits) as `[N]`.
pub fn normalise_path(path: &str) -> String {
    path.split('.')
        .enumerate()
        .map(|(i, seg)| {
            if i > 0 && !seg.is_empty() && seg.bytes().all(|b| b.is_ascii_digit()) {
                format!("[{seg}]")
            } else if i > 0 {
                format!(".{seg}")
            } else {
                seg.to_owned()
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn flattens_objects_and_arrays() {
        let v = json!({"a": [1, "NaN"], "m": {"loss": 0.5}, "s": "x,y", "b": true});
        let mut out = Vec::new();
        flatten("", &v, &mut out);
        let names: Vec<&str> = out.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["a[0]", "a[1]", "b", "m.loss", "s"]);
        assert_eq!(numeric(&out[0].1), Some(1.0));
        assert!(numeric(&out[1].1).unwrap().is_nan());
        assert_eq!(numeric(&out[2].1), Some(1.0));
        assert_eq!(numeric(&out[4].1), None);
        assert_eq!(csv_field(&out[4].1), "\"x,y\"");
        assert_eq!(csv_field(&out[1].1), "NaN");
        assert_eq!(csv_field(&json!("plain")), "plain");
        assert_eq!(csv_field(&json!("a\"b,")), "\"a\"\"b,\"");
    }

    #[test]
    fn paths_select_columns() {
        assert!(selects("x", "x"));
        assert!(!selects("x", "xy"));
        assert!(selects("requested_kpa", "requested_kpa[3]"));
        assert!(selects("requested_kpa.3", "requested_kpa[3]"));
        assert!(!selects("requested_kpa.3", "requested_kpa[4]"));
        assert!(selects("metrics", "metrics.loss"));
        assert!(selects("metrics.loss", "metrics.loss"));
        assert_eq!(normalise_path("a.0.b.12"), "a[0].b[12]");
    }
}
