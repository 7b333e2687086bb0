//! The place MLP applied to a map's nodes (their consolidated features c_j, the paper's PM) or to frames (the
//! IMAGES baseline), and the training set it learns from. `topomap train-places` and `topomap classify` use
//! these too.

use anyhow::Result;
use serde::Serialize;
use topomap_classifier::mlp::PlaceModel;
use topomap_io::bad_input;
use topomap_io::error::bad;
use topomap_io::frames::Frames;
use topomap_mapper::Map;

/// One classified vector: a node or a frame.
#[derive(Debug, Clone, Serialize)]
pub struct Classified {
    /// The node or frame index.
    pub id: usize,
    /// Its position.
    pub position: Vec<f64>,
    /// The most probable class.
    pub class: String,
    /// The probability of each of the model's classes.
    pub probabilities: Vec<f32>,
}

/// Stacks the features and `label` column of every input, as `(features, labels, dimension)`; dimensions must
/// agree. Unlabelled frames (an empty label) are left out, and counted in one status line.
pub fn training_set(inputs: &[Frames], label: &str) -> Result<(Vec<f32>, Vec<String>, usize)> {
    let m = inputs[0].feature_dims;
    let (mut features, mut labels) = (Vec::new(), Vec::new());
    let mut unlabelled = 0;
    for frames in inputs {
        frames.label_column(label)?;
        let (frames, left_out) = frames.labelled(label);
        unlabelled += left_out;
        if frames.feature_dims != m {
            return Err(bad_input!(
                "{}: {}-d features, but {} has {m}-d",
                frames.source.display(),
                frames.feature_dims,
                inputs[0].source.display()
            ));
        }
        features.extend_from_slice(&frames.features);
        labels.extend_from_slice(frames.label_column(label)?);
    }
    if unlabelled > 0 {
        topomap_io::status!(
            "{unlabelled} unlabelled frames (no `{label}` label) left out, {} frames with one",
            labels.len()
        );
    }
    if labels.is_empty() {
        return Err(bad_input!(
            "{}: no frame has a `{label}` label",
            inputs[0].source.display()
        ));
    }
    Ok((features, labels, m))
}

/// Every node's class from its consolidated features.
pub fn classify_nodes(map: &Map, model: &PlaceModel) -> Result<Vec<Classified>> {
    check_model_dims(model, map.feature_dims(), "the map")?;
    let c: Vec<f32> = (0..map.len())
        .flat_map(|j| map.node(j).c.iter().copied())
        .collect();
    let predictions = model.predict(&c, map.len()).map_err(bad)?;
    Ok(predictions
        .into_iter()
        .enumerate()
        .map(|(id, p)| Classified {
            id,
            position: map.node(id).position.to_vec(),
            class: model.classes()[p.class].clone(),
            probabilities: p.probs,
        })
        .collect())
}

/// Every frame's class from its own features.
pub fn classify_frames(frames: &Frames, model: &PlaceModel) -> Result<Vec<Classified>> {
    check_model_dims(
        model,
        frames.feature_dims,
        &frames.source.display().to_string(),
    )?;
    let predictions = model.predict(&frames.features, frames.len()).map_err(bad)?;
    Ok(predictions
        .into_iter()
        .enumerate()
        .map(|(id, p)| Classified {
            id,
            position: frames.position(id).to_vec(),
            class: model.classes()[p.class].clone(),
            probabilities: p.probs,
        })
        .collect())
}

/// Predicted classes as indices into the sorted `classes`, which must hold every class of the model.
pub fn predicted(results: &[Classified], classes: &[String]) -> Vec<usize> {
    results
        .iter()
        .map(|r| {
            classes
                .binary_search(&r.class)
                .expect("the model learned labels of the area")
        })
        .collect()
}

fn check_model_dims(model: &PlaceModel, dims: usize, what: &str) -> Result<()> {
    if model.input_dim() != dims {
        return Err(bad_input!(
            "{what} holds {dims}-d features, but the place model takes {}-d",
            model.input_dim()
        ));
    }
    Ok(())
}

/// Keeps candle's element-wise thread pool to one thread, unless `CANDLE_NUM_THREADS` says otherwise; call it
/// before any candle op, while the process has one thread (the variable is read once, when candle starts its
/// pool). The experiments spread their independent models over the cores instead: training the place MLP on
/// 4,741 COLD frames for 300 epochs took 5.3 s of CPU with candle's pool at 2 threads and 1.1 s at 1 (gemm's own
/// rayon split costs nothing extra), as candle's workers spin on arrays this small.
pub fn single_threaded_candle() {
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
}
