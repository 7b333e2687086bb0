//! The semantics end to end on real photos with real weights: EfficientNet-Lite0's ImageNet checkpoint
//! (converted by `topomap weights convert`), a map of the six photos of `model/fixtures/photos/`, and
//! `objects` and `find` on it, held to what PyTorch's `efficientnet-lite-pytorch` says of each photo
//! (`model/fixtures/efficientnet_lite0_photos.safetensors`, written by
//! `model/fixtures/make_efficientnet_fixtures.py`). The checkpoint is read where it lies beside the
//! repository (`../shared/weights/`), never copied into it; without it the test says it is skipped.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use common::{tempdir, topomap};

const CHECKPOINT: &str = "efficientnet-lite0-57934424.pth";

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

/// PyTorch's top-5 classes of each photo: (class index, name, probability), from the fixture's metadata.
fn pytorch_top5() -> BTreeMap<String, Vec<(usize, String, f64)>> {
    let path = common::workspace().join("model/fixtures/efficientnet_lite0_photos.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    serde_json::from_str(&meta.metadata().as_ref().unwrap()["top5"]).unwrap()
}

/// A map of the photos, one node each: 10 m apart (λ = 0.9 m), without persistence (Eq. (3) with γ = 0,
/// so that c_j is photo j's features and nothing else), nodes in the photos' name order.
#[test]
fn objects_and_find_name_what_pytorch_sees_in_real_photos() {
    let Some(pth) = common::shared()
        .map(|s| s.join("weights").join(CHECKPOINT))
        .filter(|p| p.is_file())
    else {
        eprintln!("SKIPPED: ../shared/weights/{CHECKPOINT} is absent");
        return;
    };
    let dir = tempdir();
    let d = dir.path();
    let weights = d.join("efficientnet-lite0.safetensors");
    topomap(["weights", "convert", &s(&pth), "-o", &s(&weights)]).ok();

    let top5 = pytorch_top5();
    let photos: Vec<&String> = top5.keys().collect();
    assert_eq!(photos.len(), 6);
    let dir_of_photos: PathBuf = common::workspace().join("model/fixtures/photos");
    let mut manifest = String::from("image,x,y\n");
    for (j, name) in photos.iter().enumerate() {
        manifest.push_str(&format!("{},{},0\n", s(&dir_of_photos.join(name)), 10 * j));
    }
    let manifest = common::write(d, "photos.csv", &manifest);
    let map = d.join("photos.map");
    topomap([
        "map",
        "-q",
        "-i",
        &s(&manifest),
        "--weights",
        &s(&weights),
        "--no-persistence",
        "-o",
        &s(&map),
    ])
    .ok();

    // The backbone comes from the map's record; the weights are given as a user with them elsewhere would.
    let objects = topomap([
        "objects",
        "--map",
        &s(&map),
        "--weights",
        &s(&weights),
        "--top",
        "5",
        "--json",
    ])
    .ok();
    let nodes: serde_json::Value = serde_json::from_str(&objects).unwrap();
    let nodes = nodes.as_array().unwrap();
    assert_eq!(nodes.len(), photos.len(), "{objects}");
    for (j, name) in photos.iter().enumerate() {
        let ours: Vec<&str> = nodes[j]["objects"]
            .as_array()
            .unwrap()
            .iter()
            .map(|o| o["class"].as_str().unwrap())
            .collect();
        let theirs: Vec<&str> = top5[*name].iter().map(|(_, c, _)| c.as_str()).collect();
        assert_eq!(
            ours[0], theirs[0],
            "{name}: top-1 {ours:?}, PyTorch {theirs:?}"
        );
        // Probabilities too, to the fixture's four decimals.
        let p = nodes[j]["objects"][0]["probability"].as_f64().unwrap();
        assert!(
            (p - top5[*name][0].2).abs() < 1e-3,
            "{name}: {p} vs {:?}",
            top5[*name][0]
        );
        eprintln!("node {j} ({name}): {ours:?}");

        // find: the node of the photo that holds the object comes first.
        let found = topomap([
            "find",
            "--map",
            &s(&map),
            "--weights",
            &s(&weights),
            "--class",
            theirs[0],
            "--top",
            "1",
            "--json",
        ])
        .ok();
        let found: serde_json::Value = serde_json::from_str(&found).unwrap();
        assert_eq!(
            found[0]["node"], j,
            "{name}: find --class {:?} gave {found}",
            theirs[0]
        );
    }
}
