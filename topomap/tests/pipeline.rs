//! The `Pipeline` against the command line's own path: a map pushed image by image equals, byte for byte, the
//! map file that extraction in batches and `topomap map` write; the incremental localizer equals a fresh one.

use std::path::PathBuf;

use topomap::io::{dataset::Dataset, features, mapfile};
use topomap::{ExtractOptions, Extractor, Localizer, Map, Params, Pipeline, DEFAULT_SLOPE};

/// Seeded camera-like images: a gradient and a few boxes whose places depend on `k`.
fn image(k: u32) -> image::RgbImage {
    image::RgbImage::from_fn(80, 60, |x, y| {
        let boxed = (x + 7 * k) % 40 < 12 && (y + 3 * k) % 30 < 10;
        let base = [(x * 3) as u8, (y * 4) as u8, (k * 37 % 256) as u8];
        image::Rgb(if boxed {
            [250, 40 + (k * 11 % 200) as u8, 30]
        } else {
            base
        })
    })
}

#[test]
fn a_map_pushed_image_by_image_equals_the_batched_extraction_and_mapping_byte_for_byte() {
    let dir = tempfile::tempdir().unwrap();
    let n = 12u32;
    let paths: Vec<PathBuf> = (0..n)
        .map(|k| {
            let path = dir.path().join(format!("img{k}.png"));
            image(k).save(&path).unwrap();
            path
        })
        .collect();
    let positions: Vec<f64> = (0..n)
        .flat_map(|k| [0.35 * f64::from(k), 0.1 * f64::from(k % 3)])
        .collect();

    // As `topomap map --input DATASET --weights W` runs: extraction in batches on two threads, then the steps.
    let net = Extractor::random(5).unwrap();
    let dataset = Dataset {
        source: dir.path().to_owned(),
        images: paths.clone(),
        position_dims: 2,
        positions: positions.clone(),
        labels: Default::default(),
    };
    let pool = rayon_pool(2);
    let frames = pool
        .install(|| {
            features::extract(
                &net,
                &dataset,
                &ExtractOptions {
                    batch: 8,
                    skip_bad: false,
                },
            )
        })
        .unwrap();
    let mut map = Map::new(Params::default(), 2, frames.feature_dims).unwrap();
    for k in 0..frames.len() {
        map.step(frames.position(k), frames.feature(k)).unwrap();
    }
    // and the features' provenance recorded as `map` records it.
    let extras = mapfile::Extras {
        provenance: frames.provenance.clone(),
        checkpoint: None,
    };
    let batched = mapfile::to_bytes_with(&map, &extras).unwrap();

    let mut p = Pipeline::new(Extractor::random(5).unwrap(), Params::default()).unwrap();
    for k in 0..n as usize {
        let img = image::open(&paths[k]).unwrap().to_rgb8();
        p.push_image(&img, &positions[2 * k..2 * k + 2]).unwrap();
        // The incremental localizer ranks as one built from scratch.
        let fresh = Localizer::new(p.map(), DEFAULT_SLOPE).unwrap();
        let v = frames.feature(k);
        assert_eq!(
            p.localize_features(v, 3).unwrap(),
            fresh.top_k(v, 3).unwrap()[0]
        );
    }
    let out = dir.path().join("pushed.map");
    p.save(&out).unwrap();
    assert!(map.len() >= 3, "{} nodes", map.len());
    assert!(
        std::fs::read(&out).unwrap() == batched,
        "the pushed map differs from the batched one"
    );

    let again = Pipeline::load(&out, Extractor::random(5).unwrap()).unwrap();
    assert_eq!(again.map().len(), map.len());
    let objects = again.node_objects(0, 5).unwrap();
    assert_eq!(objects.len(), 5);
    assert!(objects.windows(2).all(|w| w[0].1 >= w[1].1));
    assert!(matches!(
        again.node_objects(map.len(), 5),
        Err(topomap::Error::NoSuchNode { .. })
    ));

    // Other weights made other features: their extractor cannot go on with this map.
    let err = Pipeline::load(&out, Extractor::random(6).unwrap()).unwrap_err();
    assert!(err.is_bad_input());
    let msg = err.to_string();
    assert!(
        msg.contains("(weights random seed 5)")
            && msg.contains("the extractor holds")
            && msg.contains("random seed 6"),
        "{msg}"
    );
}

#[test]
fn a_map_of_other_features_is_refused_by_load() {
    let dir = tempfile::tempdir().unwrap();
    let mut map = Map::new(Params::default(), 2, 3).unwrap();
    map.step(&[0.0, 0.0], &[1.0, 2.0, 3.0]).unwrap();
    let path = dir.path().join("small.map");
    mapfile::save(&map, &path).unwrap();
    let err = Pipeline::load(&path, Extractor::random(0).unwrap()).unwrap_err();
    assert!(err.is_bad_input());
    assert!(err.to_string().contains("3-d features"), "{err}");
}

fn rayon_pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
}

/// An image's features are the same bits whatever the batch and the thread count it runs with, so that a
/// pipeline fed one image at a time builds the map that batched extraction builds.
#[test]
fn features_do_not_depend_on_the_batch_or_the_threads() {
    let net = Extractor::random(5).unwrap();
    let images: Vec<_> = (0..5).map(image).collect();
    let alone: Vec<f32> = images
        .iter()
        .flat_map(|i| net.features_of_image_alone(i).unwrap())
        .collect();
    for threads in [1, 2] {
        let pool = rayon_pool(threads);
        let batched = pool.install(|| net.features_of_images(&images)).unwrap();
        assert!(batched == alone, "{threads} threads, batch 5");
        let one = pool.install(|| net.features_of_image(&images[0])).unwrap();
        assert!(one[..] == alone[..1024], "{threads} threads, batch 1");
    }
}

/// An extractor on threads of its own runs there, whatever pool calls it, with the same bits.
#[test]
fn an_extractor_on_its_own_threads_gives_the_same_features() {
    let images: Vec<_> = (0..5).map(image).collect();
    let alone: Vec<f32> = {
        let net = Extractor::random(5).unwrap();
        images
            .iter()
            .flat_map(|i| net.features_of_image_alone(i).unwrap())
            .collect()
    };
    for threads in [1, 3] {
        let net = Extractor::random(5).unwrap().with_threads(threads).unwrap();
        assert_eq!(net.threads(), threads);
        // Called from a pool of two, it still runs on its own `threads`.
        let (features, inside) = rayon_pool(2).install(|| {
            (
                net.features_of_images(&images).unwrap(),
                net.install(rayon::current_num_threads),
            )
        });
        assert_eq!(inside, threads);
        assert!(features == alone, "{threads} threads of its own");
    }
}
