//! Trains the place MLP on the 18 object scores of one COLD sequence and reports its accuracy on another,
//! with the time per epoch.
//!
//! ```sh
//! cargo run --release -p topomap-classifier --example cold_places -- \
//!     ../shared/data/cold/freiburg_seq2_cloudy1.csv ../shared/data/cold/freiburg_seq2_cloudy2.csv [epochs] [seed] [lr]
//! ```
//!
//! candle's matrix products use `RAYON_NUM_THREADS` threads (default: all cores); on a busy machine
//! `RAYON_NUM_THREADS=1` is several times faster for inputs this small.

use std::path::Path;
use std::time::Instant;

use topomap_classifier::{PlaceModel, TrainConfig};

/// Object scores and `place` labels of a COLD table: the columns after `place` are the features.
fn read_table(path: &Path) -> (Vec<f32>, Vec<String>, usize) {
    let mut reader =
        csv::Reader::from_path(path).unwrap_or_else(|e| panic!("reading {path:?}: {e}"));
    let headers = reader.headers().expect("a header row").clone();
    let place = headers
        .iter()
        .position(|h| h == "place")
        .expect("a place column");
    let m = headers.len() - place - 1;
    let (mut features, mut labels) = (Vec::new(), Vec::new());
    for record in reader.records() {
        let record = record.expect("a well-formed row");
        labels.push(record[place].to_string());
        features.extend(
            record
                .iter()
                .skip(place + 1)
                .map(|v| v.parse::<f32>().expect("a number")),
        );
    }
    (features, labels, m)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [train, test, rest @ ..] = args.as_slice() else {
        eprintln!("usage: cold_places TRAIN.csv TEST.csv [epochs] [seed] [lr]");
        std::process::exit(2);
    };
    let epochs = rest
        .first()
        .map_or(500, |e| e.parse().expect("epochs: a number"));
    let seed = rest
        .get(1)
        .map_or(0, |s| s.parse().expect("seed: a number"));
    let lr = rest
        .get(2)
        .map_or(1e-3, |s| s.parse().expect("lr: a number"));
    let (train_x, train_y, m) = read_table(Path::new(train));
    let (test_x, test_y, test_m) = read_table(Path::new(test));
    assert_eq!(m, test_m, "both tables need the same object columns");

    let config = TrainConfig {
        epochs,
        seed,
        lr,
        ..TrainConfig::default()
    };
    let mut last_loss = f32::NAN;
    let start = Instant::now();
    let model = PlaceModel::train_with_progress(&train_x, &train_y, m, &config, &mut |_, loss| {
        last_loss = loss;
        std::ops::ControlFlow::Continue(())
    })
    .expect("training");
    let elapsed = start.elapsed();

    let accuracy = |x: &[f32], y: &[String]| {
        let predictions = model.predict(x, y.len()).expect("prediction");
        let seen: Vec<_> = y
            .iter()
            .zip(&predictions)
            .filter(|(l, _)| model.class_index(l).is_ok())
            .collect();
        let right = seen
            .iter()
            .filter(|(l, p)| &model.classes()[p.class] == *l)
            .count();
        (
            right as f64 / y.len() as f64,
            right as f64 / seen.len() as f64,
            y.len() - seen.len(),
        )
    };
    let (train_acc, _, _) = accuracy(&train_x, &train_y);
    let (test_acc, test_acc_seen, unseen) = accuracy(&test_x, &test_y);
    println!(
        "{} train rows, {} test rows, m = {m}, {} classes, {epochs} epochs, lr {lr}, seed {seed}",
        train_y.len(),
        test_y.len(),
        model.classes().len()
    );
    println!("final training loss {last_loss:.4}");
    println!("training accuracy {:.2} %", 100.0 * train_acc);
    println!(
        "test accuracy {:.2} % of all rows, {:.2} % of the rows whose class the model knows ({unseen} unknown)",
        100.0 * test_acc,
        100.0 * test_acc_seen
    );
    println!(
        "training took {:.1} ms, {:.3} ms/epoch",
        elapsed.as_secs_f64() * 1e3,
        elapsed.as_secs_f64() * 1e3 / epochs as f64
    );
}
