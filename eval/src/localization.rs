//! The paper's Section IV-F (Table V) — where on a map built from other runs of the same area was each image
//! taken?
//!
//! Per area, k-fold by sequence: for each held-out sequence, the area's other sequences are fed in a random
//! order (seeded per run) to one map, and every frame of the held-out one is localized (Eqs. (7)–(10)). A frame
//! counts as localized when a node within λ of its capture position is among its TOP-1 (TOP-k) nodes; frames
//! with no node within λ cannot be right and are left out (see [`topomap_semantics::localize`]). A run's accuracy pools the
//! frames of all its folds.
//!
//! Image replication IR simulates a robot that stops: in each map-building sequence, a share of the frames
//! (10 % by default, drawn per run) is repeated IR extra times in place. With habituation (PM) a node does not
//! consolidate a view identical to the last one it took, so the repeats change little; without it (PM−VH) every
//! repeat pulls c_j and δ_j towards one view. The draws of a run are shared by every IR and variant, so their
//! numbers compare paired.

use anyhow::Result;
use rand::seq::{index, SliceRandom};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use topomap_io::error::bad;
use topomap_io::frames::{check_dims, Frames};
use topomap_io::{bad_input, progress, status};
use topomap_mapper::{Map, Params};

use crate::experiment::Experiment;
use crate::harness::{k_fold, mean_std, need_two_sequences, run_rng, Area};
use crate::paper::{paper, LocalizationCell};
use crate::report::{self, Settings};
use topomap_semantics::localize::localize;

/// The two methods of Table V.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Variant {
    /// The method as published.
    #[serde(rename = "PM")]
    Pm,
    /// Habituation off.
    #[serde(rename = "PM-VH")]
    PmVh,
}

impl Variant {
    /// The name the paper uses.
    pub fn name(self) -> &'static str {
        match self {
            Variant::Pm => "PM",
            Variant::PmVh => "PM-VH",
        }
    }

    /// `base` for this method: PM−VH turns habituation off.
    pub fn params(self, base: Params) -> Params {
        Params {
            habituation: self == Variant::Pm && base.habituation,
            ..base
        }
    }
}

/// Everything one evaluation needs besides the data.
#[derive(Debug, Clone)]
pub struct Config {
    /// The data folder as given, for the report.
    pub data: Option<String>,
    /// The mapper's parameters of PM (PM−VH turns habituation off).
    pub params: Params,
    /// s of Eq. (8).
    pub slope: f32,
    /// k of TOP-k.
    pub top: usize,
    /// Share of replicated frames per map-building sequence.
    pub replicated: f64,
    /// The image replications IR, one experiment each.
    pub irs: Vec<usize>,
    /// The methods.
    pub variants: Vec<Variant>,
    /// Runs per area.
    pub runs: u64,
    /// Seed of the random orders and replicated frames.
    pub seed: u64,
}

/// One row of Table V: an area, a method and an IR, over all runs.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Row {
    /// The area.
    pub area: String,
    /// The method.
    pub variant: Variant,
    /// The image replication.
    pub ir: usize,
    /// TOP-1 accuracy, mean over runs.
    pub top1: f64,
    /// Its std over runs.
    pub top1_std: f64,
    /// TOP-k accuracy, mean over runs.
    pub topk: f64,
    /// Its std over runs.
    pub topk_std: f64,
    /// Frames localized per run (all folds).
    pub frames: usize,
    /// Frames with a node within λ, mean over runs.
    pub evaluated: f64,
    /// Nodes per map, mean over runs and folds.
    pub nodes: f64,
    /// The paper's TOP-1 and TOP-5 for this area, method and IR (Table V); `null` where it has none.
    pub paper: Option<LocalizationCell>,
}

/// Correct answers of one fold.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Counts {
    /// Frames right at TOP-1.
    pub top1: usize,
    /// Frames right at TOP-k.
    pub topk: usize,
    /// Frames with a node within λ.
    pub evaluated: usize,
    /// All frames.
    pub frames: usize,
    /// Nodes of the map.
    pub nodes: usize,
}

impl std::ops::AddAssign for Counts {
    fn add_assign(&mut self, o: Counts) {
        self.top1 += o.top1;
        self.topk += o.topk;
        self.evaluated += o.evaluated;
        self.frames += o.frames;
        self.nodes += o.nodes;
    }
}

/// The report of `eval localization`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    /// `localization`.
    pub experiment: String,
    /// What it ran with.
    pub settings: LocalizationSettings,
    /// One per area × method × IR; each with the paper's values.
    pub rows: Vec<Row>,
    /// What the paper's values are.
    pub paper: String,
}

/// The settings of `eval localization`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LocalizationSettings {
    /// Data, sequences, runs, seed, parameters.
    #[serde(flatten)]
    pub common: Settings,
    /// s of Eq. (8).
    pub slope: f32,
    /// k of TOP-k.
    pub top: usize,
    /// The image replications.
    pub ir: Vec<usize>,
    /// Share of replicated frames.
    pub replicated: f64,
}

/// Section IV-F (Table V): localization on maps of the area's other sequences.
pub struct Localization;

impl Experiment for Localization {
    const NAME: &'static str = "localization";
    type Input = [Area];
    type Config = Config;
    type Report = Report;

    /// Runs the experiment on every area and makes its report.
    fn run(areas: &[Area], cfg: &Config) -> Result<Report> {
        cfg.check()?;
        need_two_sequences(areas, "k-fold localization")?;
        status!(
            "localization: {} areas, {} runs, IR {:?}",
            areas.len(),
            cfg.runs,
            cfg.irs
        );
        let rows = evaluate(areas, cfg)?;
        Ok(Report {
            experiment: Localization::NAME.to_string(),
            settings: LocalizationSettings {
                common: Settings::new(
                    cfg.data.as_deref(),
                    areas,
                    Some(cfg.runs),
                    Some(cfg.seed),
                    cfg.params,
                )?,
                slope: cfg.slope,
                top: cfg.top,
                ir: cfg.irs.clone(),
                replicated: cfg.replicated,
            },
            rows,
            paper: paper().localization.note.clone(),
        })
    }

    fn markdown(report: &Report) -> String {
        markdown(report)
    }

    fn text(report: &Report) -> String {
        report.table()
    }
}

impl Config {
    /// Refuses settings that cannot run, naming the flag that sets them.
    pub fn check(&self) -> Result<()> {
        if self.runs == 0 {
            return Err(bad_input!("--runs 0: must be at least 1"));
        }
        if self.top == 0 {
            return Err(bad_input!("--top 0: must be at least 1"));
        }
        if !(0.0..=1.0).contains(&self.replicated) {
            return Err(bad_input!(
                "--replicated {}: must be a share in [0, 1]",
                self.replicated
            ));
        }
        if self.irs.is_empty() {
            return Err(bad_input!("--ir needs at least one value"));
        }
        if !(self.slope.is_finite() && self.slope > 0.0) {
            return Err(bad_input!("--slope {}: must be a number > 0", self.slope));
        }
        self.params.validate().map_err(bad)?;
        Ok(())
    }
}

/// Runs the experiment on every area: one [`Row`] per area × variant × IR, in that order.
pub fn evaluate(areas: &[Area], cfg: &Config) -> Result<Vec<Row>> {
    cfg.check()?;
    need_two_sequences(areas, "k-fold localization")?;
    // Every random choice of a run is drawn here, before the parallel work, so the numbers do not depend on
    // how rayon schedules it.
    let plans: Vec<Vec<Plan>> = areas
        .iter()
        .map(|area| {
            (0..cfg.runs)
                .map(|run| Plan::draw(area, cfg, run))
                .collect()
        })
        .collect();
    let mut jobs = Vec::new();
    for (a, area) in areas.iter().enumerate() {
        for &variant in &cfg.variants {
            for &ir in &cfg.irs {
                for run in 0..cfg.runs as usize {
                    for fold in 0..area.sequences.len() {
                        jobs.push((a, variant, ir, run, fold));
                    }
                }
            }
        }
    }
    let bar = progress::bar(jobs.len() as u64, "localization folds");
    let counts = jobs
        .par_iter()
        .map(|&(a, variant, ir, run, fold)| {
            let area = &areas[a];
            let plan = &plans[a][run];
            let counts = fold_counts(area, plan, fold, ir, variant.params(cfg.params), cfg);
            bar.inc(1);
            counts
        })
        .collect::<Result<Vec<Counts>>>()?;
    bar.finish_and_clear();

    let mut counts = counts.into_iter();
    let mut rows = Vec::new();
    for area in areas {
        for &variant in &cfg.variants {
            for &ir in &cfg.irs {
                let per_run: Vec<Counts> = (0..cfg.runs)
                    .map(|_| {
                        let mut total = Counts::default();
                        for _ in 0..area.sequences.len() {
                            total += counts.next().expect("one count per job");
                        }
                        total
                    })
                    .collect();
                rows.push(row(area, variant, ir, &per_run));
            }
        }
    }
    Ok(rows)
}

fn row(area: &Area, variant: Variant, ir: usize, per_run: &[Counts]) -> Row {
    let rate = |hits: usize, c: &Counts| {
        if c.evaluated == 0 {
            0.0
        } else {
            hits as f64 / c.evaluated as f64
        }
    };
    let top1: Vec<f64> = per_run.iter().map(|c| rate(c.top1, c)).collect();
    let topk: Vec<f64> = per_run.iter().map(|c| rate(c.topk, c)).collect();
    let (top1, top1_std) = mean_std(&top1);
    let (topk, topk_std) = mean_std(&topk);
    let folds = area.sequences.len() as f64;
    let runs = per_run.len() as f64;
    Row {
        area: area.name.clone(),
        variant,
        ir,
        top1,
        top1_std,
        topk,
        topk_std,
        frames: per_run[0].frames,
        evaluated: per_run.iter().map(|c| c.evaluated as f64).sum::<f64>() / runs,
        nodes: per_run.iter().map(|c| c.nodes as f64).sum::<f64>() / (runs * folds),
        paper: paper()
            .localization
            .cell(&area.name, ir, variant == Variant::PmVh),
    }
}

/// The random choices of one run of one area.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The order in which the area's sequences are fed (a fold skips its held-out one).
    pub order: Vec<usize>,
    /// Per sequence, which frames are replicated.
    pub replicated: Vec<Vec<bool>>,
}

impl Plan {
    /// Draws run `run`'s order and replicated frames from [`run_rng`].
    pub fn draw(area: &Area, cfg: &Config, run: u64) -> Plan {
        let mut rng = run_rng(cfg.seed, run);
        let mut order: Vec<usize> = (0..area.sequences.len()).collect();
        order.shuffle(&mut rng);
        let replicated = area
            .sequences
            .iter()
            .map(|frames| {
                let n = frames.len();
                let amount = ((n as f64) * cfg.replicated).round() as usize;
                let mut chosen = vec![false; n];
                for k in index::sample(&mut rng, n, amount.min(n)) {
                    chosen[k] = true;
                }
                chosen
            })
            .collect();
        Plan { order, replicated }
    }
}

/// Builds the map of fold `fold` (every sequence but `fold`, in the plan's order, replicated) and localizes
/// the held-out sequence on it.
pub fn fold_counts(
    area: &Area,
    plan: &Plan,
    fold: usize,
    ir: usize,
    params: Params,
    cfg: &Config,
) -> Result<Counts> {
    let map = fold_map(area, plan, fold, ir, params)?;
    let held_out = &area.sequences[fold];
    let queries = localize(&map, held_out, cfg.top, cfg.slope)?;
    let mut c = Counts {
        frames: queries.len(),
        nodes: map.len(),
        ..Counts::default()
    };
    for q in queries.iter().filter(|q| !q.truth.is_empty()) {
        c.evaluated += 1;
        c.top1 += usize::from(q.hit(1));
        c.topk += usize::from(q.hit(cfg.top));
    }
    Ok(c)
}

/// The map of fold `fold`.
pub fn fold_map(area: &Area, plan: &Plan, fold: usize, ir: usize, params: Params) -> Result<Map> {
    let first = &area.sequences[fold];
    let mut map = Map::new(params, first.position_dims, first.feature_dims).map_err(bad)?;
    for &s in &k_fold(&plan.order)[fold].rest {
        feed_replicated(&mut map, &area.sequences[s], &plan.replicated[s], ir)?;
    }
    Ok(map)
}

/// Feeds every frame to the map, each frame marked in `replicated` followed by `ir` copies of itself.
pub fn feed_replicated(
    map: &mut Map,
    frames: &Frames,
    replicated: &[bool],
    ir: usize,
) -> Result<()> {
    check_dims(map, frames)?;
    assert_eq!(
        replicated.len(),
        frames.len(),
        "one replication mark per frame"
    );
    for (k, &repeat) in replicated.iter().enumerate() {
        let copies = if repeat { 1 + ir } else { 1 };
        for _ in 0..copies {
            map.step(frames.position(k), frames.feature(k))
                .map_err(bad)?;
        }
    }
    Ok(())
}

impl Report {
    /// The text table in Table V's layout: a row per area and method, TOP-1 and TOP-k per IR, the paper's TOP-1
    /// and TOP-5 in brackets.
    pub fn table(&self) -> String {
        let k = self.settings.top;
        let irs = distinct(self.rows.iter().map(|r| r.ir));
        let mut out = format!(
            "Localization (Table V), TOP-1 / TOP-{k} accuracy, mean(std) over runs; paper's TOP-1 / TOP-5 in brackets\n{:<22} {:<6}",
            "area", "method"
        );
        for ir in &irs {
            out.push_str(&format!(" {:>47}", format!("IR = {ir}")));
        }
        out.push('\n');
        for group in self
            .rows
            .chunk_by(|a, b| a.area == b.area && a.variant == b.variant)
        {
            out.push_str(&format!(
                "{:<22} {:<6}",
                group[0].area,
                group[0].variant.name()
            ));
            for r in group {
                let paper = match &r.paper {
                    Some(p) => format!("[{:.3} / {:.3}]", p.top1.mean, p.top5.mean),
                    None => "[—]".to_string(),
                };
                out.push_str(&format!(
                    " {:>15} {:>15} {:>15}",
                    report::mean_std(r.top1, r.top1_std, 3),
                    report::mean_std(r.topk, r.topk_std, 3),
                    paper
                ));
            }
            out.push('\n');
        }
        out
    }
}

fn distinct<T: PartialEq>(items: impl Iterator<Item = T>) -> Vec<T> {
    let mut out = Vec::new();
    for x in items {
        if !out.contains(&x) {
            out.push(x);
        }
    }
    out
}

/// The report as a markdown section in Table V's layout.
fn markdown(report: &Report) -> String {
    let irs = distinct(report.rows.iter().map(|r| r.ir));
    let mut md = format!(
        "## Localization (Section IV-F, Table V)\n\n{}\nEach cell: TOP-1 / TOP-{} accuracy, mean(std) over runs; \
         {} of each map-building sequence's frames replicated IR extra times. \
         Beside each IR, the paper's TOP-1 / TOP-5 (Table V; — where it has no such area or IR).\n\n",
        report::settings_markdown(&report.settings.common),
        report.settings.top,
        percent(report.settings.replicated),
    );
    md.push_str("| area | method |");
    for ir in &irs {
        md.push_str(&format!(" IR = {ir} | paper |"));
    }
    md.push_str("\n|---|---|");
    md.push_str(&"---|---|".repeat(irs.len()));
    md.push('\n');
    for (i, group) in report
        .rows
        .chunk_by(|a, b| a.area == b.area && a.variant == b.variant)
        .enumerate()
    {
        if i > 0 {
            md.push('\n');
        }
        let (area, variant) = (&group[0].area, group[0].variant);
        md.push_str(&format!(
            "| {area} | {} |",
            variant.name().replace('-', "−")
        ));
        for r in group {
            let paper = r.paper.map_or("—".to_string(), |p| {
                format!(
                    "{} / {}",
                    report::mean_std(p.top1.mean, p.top1.std, 3),
                    report::mean_std(p.top5.mean, p.top5.std, 3)
                )
            });
            md.push_str(&format!(
                " {} / {} | {paper} |",
                report::mean_std(r.top1, r.top1_std, 3),
                report::mean_std(r.topk, r.topk_std, 3)
            ));
        }
    }
    md.push_str("\n\n");
    md
}

fn percent(share: f64) -> String {
    format!("{} %", (share * 1000.0).round() / 10.0)
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::path::PathBuf;

    use topomap_mapper::DEFAULT_SLOPE;

    use super::*;

    /// A sequence from (x, feature) pairs, y = 0.
    fn frames(name: &str, rows: &[(f64, [f32; 2])]) -> Frames {
        Frames {
            source: PathBuf::from(format!("{name}.csv")),
            position_dims: 2,
            positions: rows.iter().flat_map(|r| [r.0, 0.0]).collect(),
            feature_dims: 2,
            features: rows.iter().flat_map(|r| r.1).collect(),
            feature_names: vec!["a".into(), "b".into()],
            labels: BTreeMap::new(),
            images: vec![String::new(); rows.len()],
            provenance: None,
        }
    }

    fn config(params: Params) -> Config {
        Config {
            data: None,
            params,
            slope: DEFAULT_SLOPE,
            top: 2,
            replicated: 0.5,
            irs: vec![0, 3],
            variants: vec![Variant::Pm, Variant::PmVh],
            runs: 2,
            seed: 7,
        }
    }

    /// A walk along x where every frame's features differ from every other frame's by a squared distance
    /// of at least 1 (feature a = frame index).
    fn walk(name: &str, n: usize, offset: f32) -> Frames {
        let rows: Vec<(f64, [f32; 2])> = (0..n)
            .map(|k| (0.3 * k as f64, [k as f32 + offset, 1.0]))
            .collect();
        frames(name, &rows)
    }

    #[test]
    fn replication_repeats_each_chosen_frame_in_place() {
        let f = walk("w", 3, 0.0);
        let params = Params::default();
        let mut replicated = Map::new(params, 2, 2).unwrap();
        feed_replicated(&mut replicated, &f, &[false, true, false], 2).unwrap();
        // Frames 0, 1, 1, 1, 2 by hand.
        let mut by_hand = Map::new(params, 2, 2).unwrap();
        for k in [0, 1, 1, 1, 2] {
            by_hand.step(f.position(k), f.feature(k)).unwrap();
        }
        assert_eq!(replicated.steps(), 5);
        assert_eq!(replicated.to_parts(), by_hand.to_parts());
    }

    /// With habituation, a node does not consolidate a view identical to the last one it took: the map of a
    /// robot that stands still for a while is the map of one that does not (persistence off, so that a new
    /// node's c_η = v and the copies leave c and δ where they are). Without habituation the copies move it.
    #[test]
    fn with_habituation_replicated_frames_leave_the_map_unchanged() {
        let params = Params {
            persistence: false,
            tau: 0.5,
            alpha: 0.2,
            ..Params::default()
        };
        let area = Area {
            name: "a".into(),
            sequences: vec![
                walk("s1", 40, 0.0),
                walk("s2", 40, 0.5),
                walk("s3", 40, 0.25),
            ],
        };
        let cfg = config(params);
        let plan = Plan::draw(&area, &cfg, 0);
        assert_eq!(
            plan.replicated
                .iter()
                .map(|r| r.iter().filter(|&&b| b).count())
                .collect::<Vec<_>>(),
            vec![20, 20, 20],
            "half of each sequence's frames"
        );
        let values = |m: &Map| {
            let p = m.to_parts();
            (p.positions, p.c, p.delta, p.edges)
        };
        for fold in 0..3 {
            let still = fold_map(&area, &plan, fold, 0, params).unwrap();
            let standing = fold_map(&area, &plan, fold, 20, params).unwrap();
            assert!(standing.steps() > still.steps());
            assert_eq!(values(&standing), values(&still), "fold {fold}");
            let vh = Variant::PmVh.params(params);
            let still = fold_map(&area, &plan, fold, 0, vh).unwrap();
            let standing = fold_map(&area, &plan, fold, 20, vh).unwrap();
            assert_ne!(
                values(&standing).1,
                values(&still).1,
                "fold {fold}: PM−VH moves c"
            );
        }
    }

    /// Three places 3 m apart, each with its own view in every sequence: every frame localizes to its place.
    #[test]
    fn distinct_views_per_place_localize_perfectly() {
        let seq = |name: &str, jitter: f64| {
            let rows: Vec<(f64, [f32; 2])> = (0..30)
                .map(|k| {
                    let place = k / 10;
                    let view = [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]][place];
                    (3.0 * place as f64 + 0.02 * (k % 10) as f64 + jitter, view)
                })
                .collect();
            frames(name, &rows)
        };
        let area = Area {
            name: "a".into(),
            sequences: vec![seq("s1", 0.0), seq("s2", 0.05), seq("s3", 0.1)],
        };
        // Persistence off: a new node's c starts from its own frame instead of blending in the node the robot
        // came from, so each node's features are its place's view alone.
        let params = Params {
            persistence: false,
            ..Params::default()
        };
        let rows = evaluate(&[area], &config(params)).unwrap();
        assert_eq!(rows.len(), 4, "2 variants × 2 IR");
        for r in &rows {
            assert_eq!((r.top1, r.topk, r.top1_std), (1.0, 1.0, 0.0), "{r:?}");
            assert_eq!(r.frames, 90);
            assert_eq!(r.evaluated, 90.0);
            assert_eq!(r.nodes, 3.0);
        }
    }

    #[test]
    fn the_same_seed_gives_the_same_plan_and_another_seed_another() {
        let area = Area {
            name: "a".into(),
            sequences: vec![
                walk("s1", 50, 0.0),
                walk("s2", 50, 0.5),
                walk("s3", 50, 0.1),
            ],
        };
        let cfg = config(Params::default());
        let a = Plan::draw(&area, &cfg, 1);
        let b = Plan::draw(&area, &cfg, 1);
        assert_eq!((&a.order, &a.replicated), (&b.order, &b.replicated));
        let other = Plan::draw(&area, &Config { seed: 8, ..cfg }, 1);
        assert_ne!(a.replicated, other.replicated);
    }
}
