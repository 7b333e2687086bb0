//! What every experiment's report shares — the contract `topomap eval render` and the results page rely on —
//! and the report writer: JSON, and markdown in the paper's table layouts.
//!
//! Every report is ONE JSON object: `"experiment"` (the subcommand's name), `"settings"` ([`Settings`](crate::report::Settings): data,
//! sequences per area, runs, seed, the method's parameters, feature dimensions), the experiment's results, and
//! the paper's values beside them (`"paper"`, from [`crate::paper`]).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Result;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use topomap_io::bad_input;
use topomap_io::error::bad;
use topomap_mapper::Params;

use crate::harness::{self, Area};
use crate::{localization, objects, places, places_over_time, rooms, topology, tune};

/// The `"settings"` every report holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Settings {
    /// The data folder as given; `null` when the sequences were given one by one.
    pub data: Option<String>,
    /// Sequence names per area.
    pub sequences: BTreeMap<String, Vec<String>>,
    /// Runs per area; absent for experiments without random choices.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub runs: Option<u64>,
    /// The seed; absent for experiments without random choices.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// The mapper's parameters.
    pub params: Params,
    /// The dimension of the feature vectors the maps were built from.
    pub feature_dims: usize,
}

impl Settings {
    /// The settings of a run over `areas`.
    pub fn new(
        data: Option<&str>,
        areas: &[Area],
        runs: Option<u64>,
        seed: Option<u64>,
        params: Params,
    ) -> Result<Settings> {
        Ok(Settings {
            data: data.map(str::to_string),
            sequences: harness::sequence_names(areas),
            runs,
            seed,
            params,
            feature_dims: harness::feature_dims(areas)?,
        })
    }
}

/// A report as the JSON `--json` prints: one pretty-printed object.
pub fn json(report: &impl Serialize) -> Result<String> {
    Ok(serde_json::to_string_pretty(report)?)
}

/// Renders one experiment's report as a markdown section.
pub type Renderer = fn(&Value) -> Result<String>;

/// The experiments this build renders, by the `"experiment"` of their report.
pub const RENDERERS: [(&str, Renderer); 7] = [
    ("topology", topology::markdown),
    ("objects", objects::markdown),
    ("places", places::markdown),
    ("places-over-time", places_over_time::markdown),
    ("rooms", rooms::markdown),
    ("localization", localization::markdown),
    ("tune", tune::markdown),
];

/// One report file as its markdown section; every problem is bad input naming the file (and the key).
pub fn section(path: &Path) -> Result<String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| bad_input!("{}: cannot read: {e}", path.display()))?;
    let report: Value = serde_json::from_str(&text)
        .map_err(|e| bad_input!("{}:{}: not JSON: {e}", path.display(), e.line()))?;
    let experiment = report
        .get("experiment")
        .and_then(Value::as_str)
        .ok_or_else(|| {
            bad_input!(
                "{}: no string `experiment` at the top level: not a report of `topomap eval … --json`",
                path.display()
            )
        })?;
    let Some((_, render)) = RENDERERS.iter().find(|(name, _)| *name == experiment) else {
        let known: Vec<&str> = RENDERERS.iter().map(|(name, _)| *name).collect();
        return Err(bad_input!(
            "{}: no renderer for experiment `{experiment}` in this build (it renders: {})",
            path.display(),
            known.join(", ")
        ));
    };
    render(&report).map_err(|e| bad(e.context(path.display().to_string())))
}

/// Sections joined into one page: a blank line between them keeps each heading a heading.
pub fn join_sections(sections: &[String]) -> String {
    sections
        .iter()
        .map(|section| format!("{}\n", section.trim_end()))
        .collect::<Vec<_>>()
        .join("\n")
}

/// A typed report read back from its JSON, or an error naming the experiment.
pub fn typed<T: serde::de::DeserializeOwned>(report: &Value, experiment: &str) -> Result<T> {
    serde_json::from_value(report.clone())
        .map_err(|e| anyhow::anyhow!("not an `eval {experiment}` report: {e}"))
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
    let data = match s("data")? {
        Value::Null => "the sequences given".to_string(),
        _ => format!("`{}`", string(report, &["settings", "data"])?),
    };
    let mut text = format!(
        "Data {data}, {}-d features",
        number(report, &["settings", "feature_dims"])?
    );
    if let (Ok(runs), Ok(seed)) = (s("runs"), s("seed")) {
        text.push_str(&format!(", {runs} runs, seed {seed}"));
    }
    let on = |b: String| if b == "true" { "on" } else { "off" };
    text.push_str(&format!(
        "; λ = {}, α = {}, τ = {}, γ = {}, β = {}, persistence {}, habituation {}.",
        p("lambda")?,
        p("alpha")?,
        p("tau")?,
        p("gamma")?,
        p("beta")?,
        on(p("persistence")?),
        on(p("habituation")?),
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
