//! What every experiment's report shares — the contract `topomap eval render` and the results page rely on —
//! and the report writer: JSON, and markdown in the paper's table layouts.
//!
//! Every report is ONE JSON object: `"experiment"` (the subcommand's name), `"settings"` ([`Settings`](crate::report::Settings): data,
//! sequences per area, runs, seed, the method's parameters, feature dimensions), the experiment's results, and
//! the paper's values beside them (`"paper"`, from [`crate::paper`]).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Result;
use serde::de::{DeserializeOwned, Visitor};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use topomap_io::bad_input;
use topomap_io::error::bad;
use topomap_mapper::Params;

use crate::experiment::Experiment;
use crate::harness::{self, Area};
use crate::localization::Localization;
use crate::objects::Objects;
use crate::places::Places;
use crate::places_over_time::PlacesOverTime;
use crate::rooms::Rooms;
use crate::topology::Topology;
use crate::tune::Tune;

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

/// Renders one experiment's report, read back from its JSON, as a markdown section.
pub type Renderer = fn(&Value) -> Result<String>;

/// The experiments this build renders, by the `"experiment"` of their report.
pub const RENDERERS: [(&str, Renderer); 7] = [
    (Topology::NAME, render::<Topology>),
    (Objects::NAME, render::<Objects>),
    (Places::NAME, render::<Places>),
    (PlacesOverTime::NAME, render::<PlacesOverTime>),
    (Rooms::NAME, render::<Rooms>),
    (Localization::NAME, render::<Localization>),
    (Tune::NAME, render::<Tune>),
];

/// A report of `E` read back from its JSON, as its markdown section.
fn render<E: Experiment>(report: &Value) -> Result<String> {
    Ok(E::markdown(&typed::<E::Report>(report, E::NAME)?))
}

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

/// A typed report read back from its JSON. A report cut short names the first part it lacks (`no key `rows``)
/// before anything wrong inside the parts it has; any other problem names the experiment.
pub fn typed<T: DeserializeOwned>(report: &Value, experiment: &str) -> Result<T> {
    T::deserialize(report).map_err(|e| match missing_key::<T>(report) {
        Some(key) => bad_input!("no key `{key}` in the report"),
        None => anyhow::anyhow!("not an `eval {experiment}` report: {e}"),
    })
}

/// The first field of the struct `T` that the top level of `report` lacks.
fn missing_key<T: DeserializeOwned>(report: &Value) -> Option<&'static str> {
    let object = report.as_object()?;
    fields::<T>()
        .iter()
        .copied()
        .find(|field| !object.contains_key(*field))
}

/// The field names of the struct `T`, in order, as its derived `Deserialize` hands them to a deserializer
/// (none for a type that is not a plain struct).
fn fields<T: DeserializeOwned>() -> &'static [&'static str] {
    struct Probe(&'static [&'static str]);
    impl<'de> serde::Deserializer<'de> for &mut Probe {
        type Error = serde::de::value::Error;
        fn deserialize_any<V: Visitor<'de>>(
            self,
            _: V,
        ) -> std::result::Result<V::Value, Self::Error> {
            Err(serde::de::Error::custom("not a struct"))
        }
        fn deserialize_struct<V: Visitor<'de>>(
            self,
            _: &'static str,
            fields: &'static [&'static str],
            _: V,
        ) -> std::result::Result<V::Value, Self::Error> {
            self.0 = fields;
            Err(serde::de::Error::custom("probed"))
        }
        serde::forward_to_deserialize_any! {
            bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf option unit
            unit_struct newtype_struct seq tuple tuple_struct map enum identifier ignored_any
        }
    }
    let mut probe = Probe(&[]);
    let _ = T::deserialize(&mut probe);
    probe.0
}

/// `mean(std)` with `digits` decimals, the paper's notation.
pub fn mean_std(mean: f64, std: f64, digits: usize) -> String {
    format!("{mean:.digits$}({std:.digits$})")
}

/// A number as a report's JSON spells it once read back (`0.9`, `1.0`, `1e-6`): the settings paragraph quotes
/// the parameters the way the report file holds them.
fn json_number(x: impl Serialize) -> String {
    let text = serde_json::to_string(&x).unwrap_or_default();
    serde_json::from_str::<Value>(&text).map_or(text, |v| v.to_string())
}

/// One markdown paragraph stating a report's settings: data, features, runs and seed, parameters.
pub fn settings_markdown(settings: &Settings) -> String {
    let data = match &settings.data {
        None => "the sequences given".to_string(),
        Some(data) => format!("`{data}`"),
    };
    let mut text = format!("Data {data}, {}-d features", settings.feature_dims);
    if let (Some(runs), Some(seed)) = (settings.runs, settings.seed) {
        text.push_str(&format!(", {runs} runs, seed {seed}"));
    }
    let p = &settings.params;
    let on = |b: bool| if b { "on" } else { "off" };
    text.push_str(&format!(
        "; λ = {}, α = {}, τ = {}, γ = {}, β = {}, persistence {}, habituation {}.",
        json_number(p.lambda),
        json_number(p.alpha),
        json_number(p.tau),
        json_number(p.gamma),
        json_number(p.beta),
        on(p.persistence),
        on(p.habituation),
    ));
    for (area, names) in &settings.sequences {
        text.push_str(&format!("\n- {area}: {}", names.join(", ")));
    }
    text + "\n"
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_report_cut_short_names_the_key_it_lacks() {
        #[derive(Debug, serde::Deserialize)]
        #[allow(dead_code)]
        struct Inner {
            x: f64,
        }
        #[derive(Debug, serde::Deserialize)]
        #[allow(dead_code)]
        struct Report {
            settings: Inner,
            rows: Vec<f64>,
        }
        let r = serde_json::json!({"settings": {}});
        let err = typed::<Report>(&r, "test").unwrap_err().to_string();
        assert_eq!(err, "no key `rows` in the report");
        let r = serde_json::json!({"settings": {"x": 1.5}, "rows": ["x"]});
        let err = typed::<Report>(&r, "test").unwrap_err().to_string();
        assert!(err.starts_with("not an `eval test` report: "), "{err}");
    }

    #[test]
    fn parameters_are_quoted_as_the_json_spells_them() {
        assert_eq!(json_number(0.9f64), "0.9");
        assert_eq!(json_number(1.0f32), "1.0");
        assert_eq!(json_number(0.01f32), "0.01");
        assert_eq!(json_number(1e-6f32), "1e-6");
    }

    #[test]
    fn mean_std_uses_the_papers_notation() {
        assert_eq!(mean_std(0.30449, 0.0041, 3), "0.304(0.004)");
    }
}
