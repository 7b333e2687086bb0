//! What every experiment's `--json` shares — the contract `topomap eval render` and the results page rely on —
//! and the pieces its markdown renderers use.
//!
//! Every report is ONE JSON object: `"experiment"` (the subcommand's name), `"settings"` ([`Settings`]: data,
//! sequences per area, runs, seed, the method's parameters, feature dimensions) and the experiment's results,
//! with the paper's values beside them where the paper's numbers are known.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Result;
use serde::Serialize;
use serde_json::Value;
use topomap_mapper::Params;

use crate::inputs;
use topomap_io::frames::Frames;
use topomap_io::{bad_input, cold};

/// The sequences of one area, loaded.
#[derive(Debug, Clone)]
pub struct Area {
    /// `freiburg-paths1-2`, from [`cold::SequenceName::area`].
    pub name: String,
    /// The area's sequences in name order.
    pub sequences: Vec<Frames>,
}

/// Reads every sequence of `data`, grouped into areas by name (see [`cold::areas`]).
pub fn load_areas(data: &Path) -> Result<Vec<Area>> {
    cold::areas(data)?
        .into_iter()
        .map(|(name, files)| {
            let sequences = files
                .iter()
                .map(|p| inputs::load(p))
                .collect::<Result<Vec<Frames>>>()?;
            Ok(Area { name, sequences })
        })
        .collect()
}

/// The sequence names per area, for [`Settings::sequences`].
pub fn sequence_names(areas: &[Area]) -> BTreeMap<String, Vec<String>> {
    areas
        .iter()
        .map(|a| {
            (
                a.name.clone(),
                a.sequences.iter().map(Frames::name).collect(),
            )
        })
        .collect()
}

/// The feature dimension shared by all sequences, or a clear error naming the first that differs.
pub fn feature_dims<'a>(mut frames: impl Iterator<Item = &'a Frames>) -> Result<usize> {
    let first = frames.next().ok_or_else(|| bad_input!("no sequences"))?;
    for f in frames {
        if f.feature_dims != first.feature_dims {
            return Err(bad_input!(
                "{}: {}-d features, but {} has {}-d features",
                f.source.display(),
                f.feature_dims,
                first.source.display(),
                first.feature_dims
            ));
        }
    }
    Ok(first.feature_dims)
}

/// The `"settings"` of a report.
#[derive(Debug, Clone, Serialize)]
pub struct Settings {
    /// The `--data` folder as given.
    pub data: String,
    /// Sequence names per area.
    pub sequences: BTreeMap<String, Vec<String>>,
    /// Runs per area; absent for experiments without random choices.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub runs: Option<u64>,
    /// The seed; absent for experiments without random choices.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// The mapper's parameters.
    pub params: Params,
    /// The dimension of the feature vectors the maps were built from.
    pub feature_dims: usize,
}

/// The value at `path` (object keys and array indices, e.g. `["areas", "fr", "mean"]`) of a report, or an
/// error naming the path.
pub fn at<'a>(report: &'a Value, path: &[&str]) -> Result<&'a Value> {
    let mut v = report;
    for (i, key) in path.iter().enumerate() {
        let next = match v {
            Value::Array(items) => key.parse::<usize>().ok().and_then(|k| items.get(k)),
            _ => v.get(key),
        };
        v = next.ok_or_else(|| bad_input!("no key `{}` in the report", path[..=i].join(".")))?;
    }
    Ok(v)
}

/// The number at `path`, or an error naming the path.
pub fn number(report: &Value, path: &[&str]) -> Result<f64> {
    at(report, path)?
        .as_f64()
        .ok_or_else(|| bad_input!("`{}` is not a number in the report", path.join(".")))
}

/// The string at `path`, or an error naming the path.
pub fn string<'a>(report: &'a Value, path: &[&str]) -> Result<&'a str> {
    at(report, path)?
        .as_str()
        .ok_or_else(|| bad_input!("`{}` is not a string in the report", path.join(".")))
}

/// The object at `path`, or an error naming the path.
pub fn object<'a>(report: &'a Value, path: &[&str]) -> Result<&'a serde_json::Map<String, Value>> {
    at(report, path)?
        .as_object()
        .ok_or_else(|| bad_input!("`{}` is not an object in the report", path.join(".")))
}

/// The array at `path`, or an error naming the path.
pub fn array<'a>(report: &'a Value, path: &[&str]) -> Result<&'a [Value]> {
    at(report, path)?
        .as_array()
        .map(Vec::as_slice)
        .ok_or_else(|| bad_input!("`{}` is not an array in the report", path.join(".")))
}

/// `mean(std)` with `digits` decimals, the paper's notation.
pub fn mean_std(mean: f64, std: f64, digits: usize) -> String {
    format!("{mean:.digits$}({std:.digits$})")
}

/// One markdown paragraph stating a report's settings: data, features, runs and seed, parameters.
pub fn settings_markdown(report: &Value) -> Result<String> {
    let s = |k: &str| at(report, &["settings", k]);
    let p = |k: &str| -> Result<String> {
        Ok(s("params")?.get(k).map_or("?".into(), |v| v.to_string()))
    };
    let mut text = format!(
        "Data `{}`, {}-d features",
        string(report, &["settings", "data"])?,
        number(report, &["settings", "feature_dims"])?
    );
    if let (Ok(runs), Ok(seed)) = (s("runs"), s("seed")) {
        text.push_str(&format!(", {runs} runs, seed {seed}"));
    }
    text.push_str(&format!(
        "; λ = {}, α = {}, τ = {}, γ = {}, β = {}, persistence {}, habituation {}.",
        p("lambda")?,
        p("alpha")?,
        p("tau")?,
        p("gamma")?,
        p("beta")?,
        if p("persistence")? == "true" {
            "on"
        } else {
            "off"
        },
        if p("habituation")? == "true" {
            "on"
        } else {
            "off"
        },
    ));
    let areas = object(report, &["settings", "sequences"])?;
    for (area, names) in areas {
        let names: Vec<String> = names
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(Value::as_str)
                    .map(str::to_string)
                    .collect()
            })
            .unwrap_or_default();
        text.push_str(&format!("\n- {area}: {}", names.join(", ")));
    }
    Ok(text + "\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_into_a_report_name_what_is_missing() {
        let r = serde_json::json!({"a": {"b": [1.5, "x"]}});
        assert_eq!(number(&r, &["a", "b", "0"]).unwrap(), 1.5);
        assert_eq!(string(&r, &["a", "b", "1"]).unwrap(), "x");
        let err = number(&r, &["a", "c", "0"]).unwrap_err().to_string();
        assert_eq!(err, "no key `a.c` in the report");
        let err = number(&r, &["a", "b", "1"]).unwrap_err().to_string();
        assert_eq!(err, "`a.b.1` is not a number in the report");
    }

    #[test]
    fn mean_std_uses_the_papers_notation() {
        assert_eq!(mean_std(0.30449, 0.0041, 3), "0.304(0.004)");
    }
}
