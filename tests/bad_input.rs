//! The bad-input catalogue: every command, fed what users (and the internet) really feed it, must exit with
//! code 2 and one line `topomap: …` naming the file (or flag) and the problem, and leave no output behind —
//! no output file, no temporary file, nothing on stdout.

mod common;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use common::{tempdir, topomap, write};
use topomap_io::mapfile::{self, Checkpoint, CheckpointInput};
use topomap_io::provenance::Provenance;
use topomap_weights::{serialize, Entry};

/// A walk with 2-d features and place labels (three nodes at λ = 0.9).
const WALK: &str = "frame,x,y,place,f0,f1\n0,0,0,corridor,1,0\n1,0.1,0,corridor,1,0.5\n\
2,1,0,office,0,1\n3,1.2,0,office,0.2,1\n4,2,0,kitchen,0,0\n5,2.1,0,kitchen,0.5,0.5\n";

/// Random GoogLeNet weights, written once per run of this test binary (`topomap weights random`).
fn googlenet_weights() -> &'static Path {
    static WEIGHTS: OnceLock<PathBuf> = OnceLock::new();
    WEIGHTS.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("bad_input");
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("random-googlenet.safetensors");
        topomap([
            "weights",
            "random",
            "--seed",
            "1",
            "-o",
            path.to_str().unwrap(),
        ])
        .ok();
        path
    })
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// A safetensors file of f32 zeros with the given tensors.
fn safetensors(path: &Path, tensors: &[(&str, &[usize])], meta: &[(&str, &str)]) -> PathBuf {
    let data: Vec<Vec<u8>> = tensors
        .iter()
        .map(|(_, shape)| vec![0u8; 4 * shape.iter().product::<usize>()])
        .collect();
    let entries: Vec<Entry> = tensors
        .iter()
        .zip(&data)
        .map(|((name, shape), data)| Entry {
            name,
            dtype: safetensors::Dtype::F32,
            shape: shape.to_vec(),
            data,
        })
        .collect();
    let meta = meta
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    std::fs::write(path, serialize(&entries, &meta)).unwrap();
    path.to_path_buf()
}

/// One row of the catalogue: what is wrong, the command line, and what the message must contain.
struct Case {
    what: &'static str,
    args: Vec<String>,
    expect: Vec<&'static str>,
}

fn case(what: &'static str, args: &[&str], expect: &[&'static str]) -> Case {
    Case {
        what,
        args: args.iter().map(|a| a.to_string()).collect(),
        expect: expect.to_vec(),
    }
}

#[test]
fn every_bad_input_exits_2_with_one_line_naming_the_file_and_leaves_nothing() {
    let dir = tempdir();
    let d = dir.path();
    // Every output of the catalogue goes here; it must still be empty after each case.
    let out_dir = d.join("out");
    std::fs::create_dir(&out_dir).unwrap();
    let out = |name: &str| s(&out_dir.join(name));

    let walk = s(&write(d, "walk.csv", WALK));
    let walk_map = d.join("walk.map");
    topomap(["map", "-i", &walk, "-o", &s(&walk_map)]).ok();
    let walk_map = s(&walk_map);
    let model = s(&d.join("places.model"));
    topomap(["train-places", "-i", &walk, "--epochs", "5", "-o", &model]).ok();
    let weights = s(googlenet_weights());
    // Network features of two seeds of weights (2-d, to stay small), and a map of the first.
    let net_features = |name: &str, seed: u64| {
        let mut frames =
            topomap_io::frames::read_table(&write(d, &format!("{name}.csv"), WALK)).unwrap();
        frames.provenance = Some(Provenance {
            dims: 2,
            ..Provenance::of_extractor(&topomap_model::Extractor::random(seed).unwrap())
        });
        let path = d.join(format!("{name}.safetensors"));
        topomap_io::features::save(&frames, &path).unwrap();
        s(&path)
    };
    let seed1 = net_features("seed1", 1);
    let seed2 = net_features("seed2", 2);
    let seed1_map = s(&d.join("seed1.map"));
    topomap(["map", "-i", &seed1, "-o", &seed1_map]).ok();

    let empty_csv = s(&write(d, "empty.csv", ""));
    let header_only = s(&write(d, "header.csv", "x,y,f0\n"));
    let nan = s(&write(d, "nan.csv", "x,y,f0\n0,0,1\nNaN,0,1\n"));
    let inf_feature = s(&write(d, "inf.csv", "x,y,f0\n0,0,inf\n"));
    let dup = s(&write(d, "dup.csv", "x,y,f0,f0\n0,0,1,2\n"));
    let ragged = s(&write(d, "ragged.csv", "x,y,f0\n0,0,1\n1,0\n"));
    let no_y = s(&write(d, "noy.csv", "x,f0\n0,1\n"));
    let three_d = s(&write(d, "pos3.csv", "x,y,z,f0,f1\n0,0,0,1,2\n"));
    let three_features = s(&write(d, "three.csv", "x,y,f0,f1,f2\n0,0,1,2,3\n"));
    let no_labels = s(&write(d, "nolabels.csv", "x,y,f0,f1\n0,0,1,2\n"));
    let one_class = s(&write(
        d,
        "oneclass.csv",
        "x,y,place,f0\n0,0,office,1\n1,0,office,2\n",
    ));
    let text_input = s(&write(d, "notes.txt", "hello\n"));
    let missing = s(&d.join("missing.csv"));
    let not_a_map = s(&write(d, "text.map", "this is not a map\n"));
    let zero_map = s(&write(d, "zero.map", ""));
    let folder = d.join("folder");
    std::fs::create_dir(&folder).unwrap();
    let folder = s(&folder);
    let regular = s(&write(d, "regular.txt", "a file, not a folder\n"));

    // A map written by a newer topomap: the same file with a higher version (same length, same header size).
    let mut bytes = std::fs::read(&walk_map).unwrap();
    let at = bytes
        .windows(13)
        .position(|w| w == b"\"version\":\"2\"")
        .expect("a version-2 map (the finished map of `topomap map`)");
    bytes[at + 11] = b'9';
    let newer = d.join("newer.map");
    std::fs::write(&newer, bytes).unwrap();
    let newer = s(&newer);
    // A checkpoint of a run over another input.
    let checkpoint = d.join("checkpoint.map");
    mapfile::save_checkpoint(
        &mapfile::load(Path::new(&walk_map)).unwrap(),
        Some(&Checkpoint {
            inputs: vec![CheckpointInput {
                file: "other.csv".into(),
                frames: 10,
            }],
            input: 0,
            frame: 6,
        }),
        &checkpoint,
    )
    .unwrap();
    let checkpoint = s(&checkpoint);

    let corrupt_features = s(&write(d, "corrupt.safetensors", "garbage, not safetensors"));
    let map_as_features = d.join("map.safetensors");
    std::fs::copy(&walk_map, &map_as_features).unwrap();
    let map_as_features = s(&map_as_features);
    // Weights of another network: a classifier whose layers GoogLeNet does not have.
    let other_net = s(&safetensors(
        &d.join("resnet.safetensors"),
        &[("conv1.weight", &[4, 3, 7, 7]), ("fc.weight", &[10, 512])],
        &[],
    ));
    let empty_pth = s(&write(d, "empty.pth", ""));
    let text_pth = s(&write(
        d,
        "text.pth",
        "import os; os.system('echo pwned')\n",
    ));

    // Image datasets: a 0-byte JPEG in a COLD folder, a text file posing as an image, a badly named image.
    let zero_jpeg = d.join("seq_zero");
    std::fs::create_dir_all(zero_jpeg.join("std_cam")).unwrap();
    std::fs::write(zero_jpeg.join("std_cam/t1.0_x0.0_y0.0_a0.0.jpeg"), b"").unwrap();
    let zero_jpeg = s(&zero_jpeg);
    let bad_name = d.join("seq_name");
    std::fs::create_dir_all(bad_name.join("std_cam")).unwrap();
    std::fs::write(bad_name.join("std_cam/holiday.jpeg"), b"").unwrap();
    let bad_name = s(&bad_name);
    write(d, "readme.jpg", "a text file with an image's name\n");
    let text_image = s(&write(d, "images.csv", "image,x,y\nreadme.jpg,0,0\n"));
    let missing_image = s(&write(d, "gone.csv", "image,x,y\nnowhere.jpg,0,0\n"));
    let cold_missing = d.join("cold_empty");
    std::fs::create_dir(&cold_missing).unwrap();
    let cold_missing = s(&cold_missing);
    // Outputs that would destroy an input or a user's folder.
    let hard_link = d.join("walk-link.csv");
    std::fs::hard_link(&walk, &hard_link).unwrap();
    let hard_link = s(&hard_link);
    let dotted_walk = format!("{folder}/../walk.csv");
    let victim = d.join("victim");
    std::fs::create_dir(&victim).unwrap();
    std::fs::write(victim.join("notes.txt"), "x").unwrap();
    let victim = s(&victim);
    // A user's site whose top-level names are all names a report has, with a photo of their own inside.
    let site = d.join("site");
    std::fs::create_dir_all(site.join("frames")).unwrap();
    std::fs::write(site.join("index.html"), "<h1>mine</h1>").unwrap();
    std::fs::write(site.join("frames/family_photo.jpg"), "a photo").unwrap();
    let site = s(&site);
    let report_dir = out("rep");
    // A bag whose every image is undecodable bytes.
    let garbled_bag = d.join("garbled.mcap");
    common::ros2_bag::write_bag(&garbled_bag, 5, &[b"not a jpeg".to_vec()]);
    let garbled_bag = s(&garbled_bag);
    let zero_rows = s(&safetensors(
        &d.join("zero.safetensors"),
        &[("features", &[0, 2]), ("positions", &[0, 2])],
        &[
            ("format", "topomap-features"),
            ("version", "1"),
            ("images", "[]"),
            ("labels", "{}"),
            ("feature_names", "[]"),
        ],
    ));
    // Positions beyond the mapper's ±1e9 m, from every kind of reader: a feature-table row, a feature file's
    // row, a COLD image name, a manifest row, a TUM trajectory, and a map file's nodes at ±9e307 (which no
    // command writes: a map at ±12345.678 with those eight bytes patched).
    let far = s(&write(d, "far.csv", "x,y,f0,f1\n0,0,1,0\n1e15,1e15,1,0\n"));
    let far_features = {
        let mut frames = topomap_io::frames::read_table(Path::new(&walk)).unwrap();
        frames.positions[3] = 1e15;
        let path = d.join("far.safetensors");
        topomap_io::features::save(&frames, &path).unwrap();
        s(&path)
    };
    let far_cold = d.join("seq_far");
    std::fs::create_dir_all(far_cold.join("std_cam")).unwrap();
    std::fs::write(far_cold.join("std_cam/t1_x1e15_y1e15_a0.jpeg"), b"").unwrap();
    let far_cold = s(&far_cold);
    let far_manifest = s(&write(
        d,
        "farimages.csv",
        "image,x,y\nreadme.jpg,0,-1e15\n",
    ));
    let far_tum = d.join("tum_far");
    let tum = common::workspace().join("robot/tests/fixtures/tum");
    std::fs::create_dir_all(far_tum.join("rgb")).unwrap();
    for entry in std::fs::read_dir(tum.join("rgb")).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), far_tum.join("rgb").join(entry.file_name())).unwrap();
    }
    std::fs::copy(tum.join("rgb.txt"), far_tum.join("rgb.txt")).unwrap();
    let groundtruth = std::fs::read_to_string(tum.join("groundtruth.txt")).unwrap();
    let shifted: String = groundtruth
        .lines()
        .map(|l| match l.split_once(' ') {
            Some((t, rest)) if !l.starts_with('#') => {
                format!("{t} 1e15{}\n", &rest[rest.find(' ').unwrap()..])
            }
            _ => format!("{l}\n"),
        })
        .collect();
    std::fs::write(far_tum.join("groundtruth.txt"), shifted).unwrap();
    let far_tum = s(&far_tum);
    let huge_map = {
        let table = write(
            d,
            "marked.csv",
            "x,y,f0\n12345.678,0,1\n-12345.678,0,1\n0,0,2\n",
        );
        let path = d.join("huge.map");
        topomap(["map", "-i", &s(&table), "-o", &s(&path)]).ok();
        let mut bytes = std::fs::read(&path).unwrap();
        for (from, to) in [(12345.678f64, 9e307f64), (-12345.678, -9e307)] {
            let at = bytes
                .windows(8)
                .position(|w| w == from.to_le_bytes())
                .expect("the marker position");
            bytes[at..at + 8].copy_from_slice(&to.to_le_bytes());
        }
        std::fs::write(&path, bytes).unwrap();
        s(&path)
    };
    let cold = |name: &str| {
        let dir = d.join(name);
        std::fs::create_dir_all(dir.join("std_cam")).unwrap();
        std::fs::create_dir_all(dir.join("localization")).unwrap();
        std::fs::write(dir.join("std_cam/t1.0_x0.0_y0.0_a0.0.jpeg"), b"").unwrap();
        dir
    };
    let lst_folder = cold("seq_lst_folder");
    std::fs::create_dir(lst_folder.join("localization/places.lst")).unwrap();
    let lst_folder = s(&lst_folder);
    let lst_conflict = cold("seq_lst_conflict");
    std::fs::write(
        lst_conflict.join("localization/places.lst"),
        "t1.0_x0.0_y0.0_a0.0.jpeg CR-A\nt1.0_x0.0_y0.0_a0.0.jpeg KT-A\n",
    )
    .unwrap();
    let lst_conflict = s(&lst_conflict);
    let pickled = d.join("googlenet.pth");
    std::fs::write(&pickled, b"\x80\x02}q\x00.").unwrap();
    let pickled = s(&pickled);
    std::os::unix::fs::symlink("/dev/zero", d.join("zero.csv")).unwrap();
    let zero_csv = s(&d.join("zero.csv"));
    let dev_image = s(&write(d, "devzero.csv", "image,x,y\n/dev/zero,0,0\n"));
    let big_field = s(&write(
        d,
        "big.csv",
        &format!("x,y,f0\n0,0,\x1b[31m{}\n", "9".repeat(1 << 20)),
    ));
    let long_line = s(&write(d, "long.csv", &"x".repeat(17 << 20)));
    // Robot data: a bag cut in half, an image encoding the readers refuse, a manifest with a stray column.
    let robot = common::workspace().join("robot/tests/fixtures");
    let bag = std::fs::read(robot.join("ros1.bag")).unwrap();
    let cut_bag = d.join("cut.bag");
    std::fs::write(&cut_bag, &bag[..bag.len() / 2]).unwrap();
    let cut_bag = s(&cut_bag);
    let bad_bag = s(&robot.join("ros2_bad"));
    let stray_column = s(&write(
        d,
        "stray.csv",
        "image,x,y,yaw,heading\nreadme.jpg,0,0,0,1\n",
    ));

    #[rustfmt::skip]
    let cases = vec![
        // map: feature tables
        case("empty CSV", &["map", "-i", &empty_csv, "-o", &out("a.map")], &["empty.csv", "empty file"]),
        case("header only", &["map", "-i", &header_only, "-o", &out("a.map")], &["header.csv", "no rows"]),
        case("NaN position", &["map", "-i", &nan, "-o", &out("a.map")], &["nan.csv:3", "`x`", "not a finite number"]),
        case("infinite feature", &["map", "-i", &inf_feature, "-o", &out("a.map")], &["inf.csv:2", "`f0`", "not a finite"]),
        case("duplicate CSV header", &["map", "-i", &dup, "-o", &out("a.map")], &["dup.csv:1", "duplicate column `f0`"]),
        case("ragged row", &["map", "-i", &ragged, "-o", &out("a.map")], &["ragged.csv:3", "2 fields", "3 columns"]),
        case("no y column", &["map", "-i", &no_y, "-o", &out("a.map")], &["noy.csv:1", "no `y` column"]),
        case("missing input", &["map", "-i", &missing, "-o", &out("a.map")], &["missing.csv", "cannot open"]),
        case("unknown input kind", &["map", "-i", &text_input, "-o", &out("a.map")], &["notes.txt", "unknown input kind"]),
        case("a folder that is no dataset", &["map", "-i", &folder, "-o", &out("a.map")], &["folder", "not a COLD sequence folder"]),
        case("inputs whose features other weights made", &["map", "-i", &seed1, "-i", &seed2, "-o", &out("a.map")], &["--input ", "seed1.safetensors holds 2-d googlenet features (weights random seed 1)", "seed2.safetensors holds 2-d googlenet features (weights random seed 2)"]),
        case("a map and queries made by other weights", &["localize", "--map", &seed1_map, "-i", &seed2], &["--map ", "seed1.map holds", "random seed 1", "seed2.safetensors holds", "random seed 2"]),
        case("a map continued with other weights' features", &["map", "-i", &seed2, "--resume", &seed1_map, "-o", &out("a.map")], &["--resume ", "random seed 1", "random seed 2"]),
        case("a place model of table columns on network features", &["classify", "--model", &model, "-i", &seed1], &["--model ", "places.model holds 2-d features (table columns f0, f1)", "random seed 1"]),
        case("mismatched feature dims between inputs", &["map", "-i", &walk, "-i", &three_features, "-o", &out("a.map")], &["three.csv", "3-d features", "2-d"]),
        case("mismatched feature dims between map and input", &["map", "-i", &three_features, "--resume", &walk_map, "-o", &out("a.map")], &["three.csv", "3-d features, but the map holds 2-d"]),
        case("corrupt feature file", &["map", "-i", &corrupt_features, "-o", &out("a.map")], &["corrupt.safetensors", "not a feature file"]),
        case("a map given as features", &["map", "-i", &map_as_features, "-o", &out("a.map")], &["map.safetensors", "map file, not a feature file"]),
        // map: parameters and outputs
        case("negative lambda", &["map", "-i", &walk, "-o", &out("a.map"), "--lambda=-1"], &["lambda", "-1", "out of range"]),
        case("zero alpha", &["map", "-i", &walk, "-o", &out("a.map"), "--alpha", "0"], &["alpha", "0", "out of range"]),
        case("gamma above 1", &["map", "-i", &walk, "-o", &out("a.map"), "--gamma", "1.5"], &["gamma", "1.5"]),
        case("zero checkpoint interval", &["map", "-i", &walk, "-o", &out("a.map"), "--checkpoint-every", "0"], &["--checkpoint-every", "at least 1"]),
        case("output is a folder", &["map", "-i", &walk, "-o", &s(&out_dir)], &["out", "is a directory"]),
        case("output inside a regular file", &["map", "-i", &walk, "-o", &format!("{regular}/a.map")], &["regular.txt", "not a folder"]),
        case("output folder missing", &["map", "-i", &walk, "-o", &out("no/such/a.map")], &["a.map", "does not exist"]),
        // map files
        case("resume from a text file", &["map", "-i", &walk, "--resume", &not_a_map, "-o", &out("a.map")], &["text.map", "not a topomap map file"]),
        case("map from a newer format version", &["map", "-i", &walk, "--resume", &newer, "-o", &out("a.map")], &["newer.map", "version 9 is newer"]),
        case("resume with other parameters", &["map", "-i", &walk, "--resume", &walk_map, "--lambda", "2", "-o", &out("a.map")], &["walk.map", "parameter"]),
        case("checkpoint of a run over other inputs", &["map", "-i", &walk, "--resume", &checkpoint, "-o", &out("a.map")], &["checkpoint.map", "other.csv (10 frames)", "walk.csv (6 frames)"]),
        case("export a 0-byte map", &["export", "--map", &zero_map], &["zero.map", "not a topomap map file"]),
        case("export a missing map", &["export", "--map", &s(&d.join("gone.map"))], &["gone.map", "cannot read"]),
        case("export a folder", &["export", "--map", &folder], &["folder", "cannot read"]),
        // plot
        case("plot to an unknown format", &["plot", "--map", &walk_map, "-i", &walk, "-o", &out("fig.jpg")], &["fig.jpg", "svg", "png"]),
        case("plot zero width", &["plot", "--map", &walk_map, "-o", &out("fig.svg"), "--width", "0"], &["--width", "0"]),
        case("plot a bad trajectory", &["plot", "--map", &walk_map, "-i", &nan, "-o", &out("fig.svg")], &["nan.csv:3", "not a finite"]),
        case("map given labels", &["map", "-i", &walk, "--labels", &walk, "-o", &out("l.map")], &["--labels", "walk.csv", "`topomap map` does not use labels"]),
        // localize
        case("localize top 0", &["localize", "--map", &walk_map, "-i", &walk, "--top", "0"], &["--top", "at least 1"]),
        case("localize zero slope", &["localize", "--map", &walk_map, "-i", &walk, "--slope", "0"], &["slope", "0"]),
        case("localize mismatched dims", &["localize", "--map", &walk_map, "-i", &three_features], &["three.csv", "3-d features", "2-d"]),
        case("localize 3-d positions on a 2-d map", &["localize", "--map", &walk_map, "-i", &three_d], &["pos3.csv", "3-d positions, but the map holds 2-d"]),
        // train-places and classify
        case("unknown label column", &["train-places", "-i", &walk, "--label", "room", "-o", &out("p.model")], &["walk.csv", "no `room` labels", "place"]),
        case("no label columns at all", &["train-places", "-i", &no_labels, "-o", &out("p.model")], &["nolabels.csv", "no `place` labels", "none"]),
        case("a single class", &["train-places", "-i", &one_class, "-o", &out("p.model")], &["oneclass.csv", "`place` labels", "\"office\"", "two classes"]),
        case("zero epochs", &["train-places", "-i", &walk, "--epochs", "0", "-o", &out("p.model")], &["--epochs 0", "at least 1"]),
        case("zero hidden units", &["train-places", "-i", &walk, "--hidden", "0", "-o", &out("p.model")], &["--hidden 0", "at least 1"]),
        case("negative learning rate", &["train-places", "-i", &walk, "--lr=-0.1", "-o", &out("p.model")], &["--lr -0.1", "> 0"]),
        case("classify with a text model", &["classify", "--map", &walk_map, "--model", &text_input], &["notes.txt"]),
        case("classify with a map as the model", &["classify", "--map", &walk_map, "--model", &walk_map], &["walk.map"]),
        case("classify mismatched dims", &["classify", "-i", &three_features, "--model", &model], &["three.csv", "3"]),
        // objects and find
        case("objects without fc weights", &["objects", "--map", &walk_map, "--weights", &other_net], &["resnet.safetensors", "neither GoogLeNet's nor EfficientNet-Lite0's tensors"]),
        case("objects on a 2-d map", &["objects", "--map", &walk_map, "--weights", &weights], &["walk.map", "2-d features", "1024-d"]),
        case("find an unknown class", &["find", "--map", &walk_map, "--weights", &weights, "--class", "unicorn"], &["unicorn"]),
        case("objects top 0", &["objects", "--map", &walk_map, "--weights", &weights, "--top", "0"], &["--top", "at least 1"]),
        // extract (images through GoogLeNet)
        case("a 0-byte JPEG", &["extract", "-i", &zero_jpeg, "--weights", &weights, "-o", &out("f.safetensors")], &["t1.0_x0.0_y0.0_a0.0.jpeg"]),
        case("a text file as an image", &["extract", "-i", &text_image, "--weights", &weights, "-o", &out("f.safetensors")], &["readme.jpg"]),
        case("a missing image", &["extract", "-i", &missing_image, "--weights", &weights, "-o", &out("f.safetensors")], &["nowhere.jpg"]),
        case("a badly named COLD image", &["extract", "-i", &bad_name, "--weights", &weights, "-o", &out("f.safetensors")], &["holiday.jpeg", "not a COLD image name"]),
        case("a COLD folder without std_cam", &["extract", "-i", &cold_missing, "--weights", &weights, "-o", &out("f.safetensors")], &["cold_empty", "std_cam"]),
        case("weights of another network", &["extract", "-i", &text_image, "--weights", &other_net, "-o", &out("f.safetensors")], &["resnet.safetensors", "neither GoogLeNet's nor EfficientNet-Lite0's tensors", "no conv1.conv.weight or _conv_stem.weight"]),
        case("weights that are not safetensors", &["extract", "-i", &text_image, "--weights", &text_input, "-o", &out("f.safetensors")], &["notes.txt"]),
        case("extract a feature table", &["extract", "-i", &walk, "--weights", &weights, "-o", &out("f.safetensors")], &["walk.csv", "not an image dataset"]),
        case("zero threads", &["extract", "-i", &text_image, "--weights", &weights, "--threads", "0", "-o", &out("f.safetensors")], &["--threads", "at least 1"]),
        case("zero batch", &["extract", "-i", &text_image, "--weights", &weights, "--batch", "0", "-o", &out("f.safetensors")], &["--batch", "at least 1"]),
        case("bf16 on the reference network", &["extract", "-i", &text_image, "--weights", &weights, "--reference-cnn", "--precision", "bf16", "-o", &out("f.safetensors")], &["--precision bf16", "--reference-cnn", "f32 only"]),
        // weights
        case("convert a 0-byte .pth", &["weights", "convert", &empty_pth, "-o", &out("w.safetensors")], &["empty.pth"]),
        case("convert a text file posing as .pth", &["weights", "convert", &text_pth, "-o", &out("w.safetensors")], &["text.pth"]),
        case("inspect a text file", &["weights", "inspect", &text_input], &["notes.txt"]),
        case("random weights into a folder", &["weights", "random", "-o", &s(&out_dir)], &["out", "is a directory"]),
        // eval
        case("eval topology with zero runs", &["eval", "topology", "--data", &folder, "--runs", "0"], &["--runs", "at least 1"]),
        case("eval topology on a missing folder", &["eval", "topology", "--data", &s(&d.join("nodata"))], &["nodata"]),
        case("eval topology on a folder without sequences", &["eval", "topology", "--data", &folder], &["folder"]),
        // numeric flags beyond their ranges: no panic, abort or unbounded memory
        case("a batch of 2^63", &["extract", "-i", &text_image, "--weights", &weights, "--batch", "9223372036854775808", "-o", &out("f.safetensors")], &["--batch 9223372036854775808", "at most 1024"]),
        case("2^64-1 threads", &["extract", "-i", &text_image, "--weights", &weights, "--threads", "18446744073709551615", "-o", &out("f.safetensors")], &["--threads", "at most 256"]),
        case("100000 threads", &["extract", "-i", &text_image, "--weights", &weights, "--threads", "100000", "-o", &out("f.safetensors")], &["--threads 100000", "at most 256"]),
        case("10^8 hidden units", &["train-places", "-i", &walk, "--hidden", "100000000", "-o", &out("p.model")], &["--hidden 100000000", "at most 10000"]),
        case("a demo of 10^9 frames", &["demo", "--frames", "1000000000", "--output", &out("report")], &["--frames 1000000000", "at most 20000"]),
        case("localize top 10^6", &["localize", "--map", &walk_map, "-i", &walk, "--top", "1000000"], &["--top 1000000", "at most 1000"]),
        case("a .pth given as --weights", &["extract", "-i", &text_image, "--weights", &pickled, "-o", &out("f.safetensors")], &["googlenet.pth", "PyTorch checkpoint", "topomap weights convert"]),
        case("a device as a feature table", &["map", "-i", &zero_csv, "-o", &out("a.map")], &["zero.csv", "not a regular file"]),
        case("a device as an image", &["extract", "-i", &dev_image, "--weights", &weights, "-o", &out("f.safetensors")], &["/dev/zero", "not a regular file"]),
        case("a CSV of one endless line", &["map", "-i", &long_line, "-o", &out("a.map")], &["long.csv", "line 1 is longer than"]),
        case("a 1 MB field with terminal escapes", &["map", "-i", &big_field, "-o", &out("a.map")], &["big.csv:2", "is not a number", "\\u{1b}", "…"]),
        case("places.lst as a folder", &["extract", "-i", &lst_folder, "--weights", &weights, "-o", &out("f.safetensors")], &["places.lst", "is not a file"]),
        case("places.lst with conflicting lines", &["extract", "-i", &lst_conflict, "--weights", &weights, "-o", &out("f.safetensors")], &["places.lst:2", "labelled KT-A here and CR-A"]),
        case("a feature file of 0 frames", &["map", "-i", &zero_rows, "-o", &out("a.map")], &["zero.safetensors", "no frames"]),
        // positions beyond ±1e9 m and λ beyond 1e-6..=1e9 m: refused as they are read, never a hang
        case("plot positions at ±9e307", &["plot", "--map", &huge_map, "-o", &out("fig.svg")], &["huge.map", "node 0", "9e307", "outside -1e9..=1e9 m"]),
        case("view positions at ±9e307", &["view", "--map", &huge_map, "-o", &out("v.html")], &["huge.map", "node 0", "9e307", "outside -1e9..=1e9 m"]),
        case("map a row at 1e15", &["map", "-i", &far, "-o", &out("a.map")], &["far.csv:3", "`x`", "`1e15`", "outside -1e9..=1e9 m"]),
        case("localize a row at 1e15", &["localize", "--map", &walk_map, "-i", &far], &["far.csv:3", "`1e15`", "outside"]),
        case("export with a row at 1e15", &["export", "--map", &walk_map, "-i", &far], &["far.csv:3", "`1e15`", "outside"]),
        case("view with a row at 1e15", &["view", "--map", &walk_map, "-i", &far, "-o", &out("v.html")], &["far.csv:3", "`1e15`", "outside"]),
        case("plot a row at 1e15", &["plot", "--map", &walk_map, "-i", &far, "-o", &out("fig.svg")], &["far.csv:3", "`1e15`", "outside"]),
        case("a feature file row at 1e15", &["map", "-i", &far_features, "-o", &out("a.map")], &["far.safetensors", "row 1", "1e15", "outside"]),
        case("a COLD image at 1e15", &["map", "-i", &far_cold, "--weights", &weights, "-o", &out("a.map")], &["t1_x1e15_y1e15_a0.jpeg", "1e15", "outside"]),
        case("a manifest row at -1e15", &["map", "-i", &far_manifest, "--weights", &weights, "-o", &out("a.map")], &["farimages.csv:2", "-1e15", "outside"]),
        case("a TUM pose at 1e15", &["map", "-i", &far_tum, "--weights", &weights, "-o", &out("a.map")], &["tum_far", "its pose", "1e15", "outside"]),
        case("lambda 1e-12", &["map", "-i", &walk, "-o", &out("a.map"), "--lambda", "1e-12"], &["lambda = 1e-12", "out of range", "1e-6 to 1e9"]),
        case("lambda 1e300", &["map", "-i", &walk, "-o", &out("a.map"), "--lambda", "1e300"], &["lambda = 1e300", "out of range"]),
        // outputs that are inputs, or folders the project did not make
        case("map output = input", &["map", "-i", &walk, "-o", &walk], &["--output", "walk.csv", "is the input"]),
        case("map output = input by a hard link", &["map", "-i", &walk, "-o", &hard_link], &["walk-link.csv", "is the input"]),
        case("map output = input by another path", &["map", "-i", &walk, "-o", &dotted_walk], &["is the input"]),
        case("map output = the feature file read", &["map", "-i", &corrupt_features, "-o", &corrupt_features], &["corrupt.safetensors", "is the input"]),
        case("extract output = manifest", &["extract", "-i", &text_image, "--weights", &weights, "-o", &text_image], &["images.csv", "is the input"]),
        case("extract output = weights", &["extract", "-i", &text_image, "--weights", &weights, "-o", &weights], &["random-googlenet.safetensors", "is the input"]),
        case("convert output = input", &["weights", "convert", &text_pth, "-o", &text_pth], &["text.pth", "is the input"]),
        case("plot output = map", &["plot", "--map", &walk_map, "-o", &walk_map], &["walk.map", "is the input"]),
        case("train-places output = input", &["train-places", "-i", &walk, "-o", &walk], &["walk.csv", "is the input"]),
        case("demo into a folder that is not a report", &["demo", "--frames", "90", "--output", &victim], &["victim", "not a demo report", "--force"]),
        case("demo into a file", &["demo", "--frames", "90", "--output", &walk], &["walk.csv", "is a file"]),
        case("a bag of undecodable images under --skip-bad", &["extract", "-i", &garbled_bag, "--skip-bad", "--weights", &weights, "-o", &out("f.safetensors")], &["garbled.mcap", "no image could be decoded", "5 undecodable"]),
        case("demo into a folder of report names without the marker", &["demo", "--frames", "90", "--output", &site], &["site", "not a demo report", "frames/family_photo.jpg", "--force"]),
        case("demo whose world is its report", &["demo", "--frames", "90", "--output", &report_dir, "--write-world", &report_dir], &["--write-world", "rep", "one folder holds the other"]),
        case("demo whose world is inside its report", &["demo", "--frames", "90", "--output", &report_dir, "--write-world", &format!("{report_dir}/world")], &["--write-world", "rep/world", "does not exist"]),
        case("demo whose report is inside its world", &["demo", "--frames", "90", "--output", &format!("{}/rep", out("world")), "--write-world", &out("world")], &["--output", "world/rep", "does not exist"]),
        // robot data
        case("a truncated bag", &["extract", "-i", &cut_bag, "--image-topic", "/camera/rgb", "--pose-topic", "/odom", "--weights", &weights, "-o", &out("f.safetensors")], &["cut.bag", "truncated"]),
        case("an unknown image encoding", &["extract", "-i", &bad_bag, "--image-topic", "/camera/depth", "--pose-topic", "/pose", "--weights", &weights, "-o", &out("f.safetensors")], &["ros2_bad.mcap", "/camera/depth", "16UC1"]),
        case("a manifest with an unknown column", &["map", "-i", &stray_column, "--weights", &weights, "-o", &out("a.map")], &["stray.csv", "unknown column `heading`"]),
        case("a bag without weights", &["map", "-i", &cut_bag, "-o", &out("a.map")], &["cut.bag"]),
        case("a zero pose gap", &["map", "-i", &bad_bag, "--max-pose-gap", "0", "--weights", &weights, "-o", &out("a.map")], &["--max-pose-gap"]),
        case("pose frames without a child", &["map", "-i", &bad_bag, "--pose-frames", "odom", "--weights", &weights, "-o", &out("a.map")], &["--pose-frames", "PARENT,CHILD"]),
    ];
    assert!(cases.len() >= 30);

    let mut failures = Vec::new();
    for c in &cases {
        let run = topomap(&c.args);
        let msg = run.stderr.trim_end();
        let mut problems = Vec::new();
        if run.code != 2 {
            problems.push(format!("exit code {}", run.code));
        }
        if msg.lines().count() != 1 || !msg.starts_with("topomap: ") {
            problems.push("not one `topomap: …` line".to_string());
        }
        if msg.len() > 400 {
            problems.push(format!("a {}-character line", msg.len()));
        }
        for part in &c.expect {
            if !msg.contains(part) {
                problems.push(format!("no {part:?}"));
            }
        }
        if !run.stdout.is_empty() {
            problems.push(format!("stdout: {:?}", run.stdout));
        }
        let left: Vec<String> = std::fs::read_dir(&out_dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        if !left.is_empty() {
            problems.push(format!("left behind: {left:?}"));
            for name in left {
                let p = out_dir.join(name);
                let _ = std::fs::remove_file(&p).or_else(|_| std::fs::remove_dir_all(&p));
            }
        }
        if std::env::var_os("TOPOMAP_SHOW_MESSAGES").is_some() {
            eprintln!("{}: {msg}", c.what);
        }
        if !problems.is_empty() {
            failures.push(format!(
                "{}: {}\n    stderr: {msg}",
                c.what,
                problems.join("; ")
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
    assert_eq!(
        std::fs::read_to_string(Path::new(&victim).join("notes.txt")).unwrap(),
        "x",
        "the folder given to demo was touched"
    );
    assert_eq!(
        std::fs::read_to_string(Path::new(&site).join("frames/family_photo.jpg")).unwrap(),
        "a photo",
        "the user's photo was deleted"
    );
    assert_eq!(
        std::fs::read_to_string(&walk).unwrap(),
        WALK,
        "an input was touched"
    );
    let temps: Vec<_> = std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(temps.is_empty(), "temporary files left: {temps:?}");
}

/// What the user named as an output is respected: a link is followed and kept, a device is written in place,
/// `-` is standard output, new files get `0666 & !umask` and replaced ones keep their mode; a failed write to
/// standard output is one line and exit code 1, a closed pipe a quiet end.
#[test]
fn outputs_follow_links_write_devices_in_place_and_respect_the_umask() {
    use std::os::unix::fs::{FileTypeExt, PermissionsExt};
    use std::process::Command;

    let dir = tempdir();
    let d = dir.path();
    let walk = s(&write(d, "walk.csv", WALK));
    let bin = env!("CARGO_BIN_EXE_topomap");
    let sh = |script: &str| {
        let out = Command::new("bash")
            .arg("-c")
            .arg(script)
            .env("TOPOMAP", bin)
            .current_dir(d)
            .output()
            .unwrap();
        (
            out.status.code().unwrap_or(-1),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };

    // A dangling link: its target is created, the link stays a link.
    std::os::unix::fs::symlink("real.map", d.join("link.map")).unwrap();
    topomap(["map", "-i", &walk, "-o", &s(&d.join("link.map"))]).ok();
    assert!(std::fs::symlink_metadata(d.join("link.map"))
        .unwrap()
        .file_type()
        .is_symlink());
    let real = std::fs::read(d.join("real.map")).unwrap();
    assert!(mapfile::load(&d.join("real.map")).is_ok());

    // `-o -`: the same bytes on standard output.
    let out = Command::new(bin)
        .args(["map", "-q", "-i", &walk, "-o", "-"])
        .output()
        .unwrap();
    assert!(out.status.success());
    assert_eq!(out.stdout, real);

    // A device is written in place.
    topomap(["map", "-i", &walk, "-o", "/dev/null"]).ok();
    assert!(std::fs::metadata("/dev/null")
        .unwrap()
        .file_type()
        .is_char_device());

    // Modes: the umask decides a new file's, a replaced file keeps its own.
    let (code, err) = sh(r#"umask 002 && "$TOPOMAP" map -q -i walk.csv -o mode.map"#);
    assert_eq!(code, 0, "{err}");
    let mode = |p: &str| std::fs::metadata(d.join(p)).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode("mode.map"), 0o664);
    std::fs::set_permissions(d.join("mode.map"), std::fs::Permissions::from_mode(0o640)).unwrap();
    let (code, err) = sh(r#"umask 077 && "$TOPOMAP" map -q -i walk.csv -o mode.map"#);
    assert_eq!(code, 0, "{err}");
    assert_eq!(mode("mode.map"), 0o640);

    // A full standard output: exit code 1 and one line; a closed pipe: a quiet end.
    let weights = s(googlenet_weights());
    let (code, err) = sh(&format!(
        r#""$TOPOMAP" weights inspect {weights} > /dev/full"#
    ));
    assert_eq!(code, 1, "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("standard output"), "{err}");
    let (code, err) = sh(&format!(
        r#"set -o pipefail; "$TOPOMAP" weights inspect {weights} | head -c 10 > /dev/null"#
    ));
    assert_eq!((code, err.as_str()), (0, ""));
    // A closed standard output (`>&-`): nothing can be written, which is a failure, not a success.
    let exported = s(&d.join("mode.map"));
    for command in [
        format!(r#""$TOPOMAP" export --map {exported} --format json >&-"#),
        format!(r#""$TOPOMAP" weights inspect {weights} >&-"#),
    ] {
        let (code, err) = sh(&command);
        assert_eq!(code, 1, "{command}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(err.contains("writing to standard output"), "{err}");
    }
    // `/dev/null` opened for reading and writing (as Python's `subprocess.DEVNULL` gives it) is an open output.
    for mode in ["1<>/dev/null", "> /dev/null"] {
        let (code, err) = sh(&format!(
            r#""$TOPOMAP" export --map {exported} --format json {mode}"#
        ));
        assert_eq!((code, err.as_str()), (0, ""), "{mode}");
    }
}

/// A map with no node (the library can write one) is drawn, not a hang.
#[test]
fn plot_draws_a_map_without_nodes() {
    let dir = tempdir();
    let empty = dir.path().join("empty.map");
    let map = topomap_mapper::Map::new(topomap_mapper::Params::default(), 2, 3).unwrap();
    mapfile::save(&map, &empty).unwrap();
    let fig = dir.path().join("empty.svg");
    topomap(["plot", "--map", &s(&empty), "-o", &s(&fig)]).ok();
    assert!(std::fs::read_to_string(&fig).unwrap().starts_with("<svg"));
}

/// Not a check: the entry point through which `common::hostile::run_measured` runs the binary from a fresh
/// process, so that its peak memory is its own (in the suite, without the launcher's variable, it returns).
#[test]
fn measure_launcher() {
    common::hostile::launch_if_asked();
}

/// The most memory a refused bomb may take: the binary's own (about 20 MiB) and room to spare, far below what
/// any of them declares (hundreds of MiB to GiB).
const BOMB_BUDGET_MIB: u64 = 100;

/// What a command that loads the network may take beyond that: GoogLeNet's 6.6 M parameters as f32 (27 MB),
/// read from their file, and candle's copies of them.
const NETWORK_MIB: u64 = 100;

/// Each hostile input ends within this; a hang would otherwise stall the catalogue.
const HANG_LIMIT: std::time::Duration = std::time::Duration::from_secs(60);

/// Asserts a measured run refused bad input in one line containing `expect`, within `budget_mib`.
fn refused_within(m: common::hostile::Measured, budget_mib: u64, expect: &[&str]) {
    eprintln!(
        "peak {} MiB (budget {budget_mib}): {}",
        m.peak_mib,
        m.run.stderr.trim_end()
    );
    assert!(
        m.peak_mib < budget_mib,
        "peak memory {} MiB, over the budget of {budget_mib} MiB; stderr: {}",
        m.peak_mib,
        m.run.stderr
    );
    m.run.bad_input(expect);
}

/// Asserts a measured run of `info` read past damage with one warning line containing `expect`, within
/// `budget_mib`.
fn read_past_within(m: common::hostile::Measured, budget_mib: u64, expect: &[&str]) {
    eprintln!(
        "peak {} MiB (budget {budget_mib}): {}",
        m.peak_mib,
        m.run.stderr.trim_end()
    );
    assert!(
        m.peak_mib < budget_mib,
        "peak memory {} MiB, over the budget of {budget_mib} MiB; stderr: {}",
        m.peak_mib,
        m.run.stderr
    );
    assert_eq!(m.run.code, 0, "{}", m.run.stderr);
    let warning = m.run.stderr.trim_end();
    assert_eq!(warning.lines().count(), 1, "{warning}");
    assert!(warning.starts_with("topomap: warning: "), "{warning}");
    for part in expect {
        assert!(
            warning.contains(part),
            "{warning:?} does not contain {part:?}"
        );
    }
}

/// Decompression bombs: chunks that honestly expand past the chunk limit (zstd of zeros, 10000 : 1; bzip2 of
/// zeros), and chunks whose header understates what they expand to. `info` reads past each (a chunk that does
/// not decompress is damage), naming the file, the chunk's offset and the sizes in its warning, having
/// decompressed at most what the header states.
#[test]
fn decompression_bombs_are_refused_within_a_memory_budget() {
    use common::hostile::{
        bz2_zeros, lz4_zeros, mcap_with_chunk, ros1_with_chunk, run_measured, zstd_zeros,
    };
    let dir = tempdir();
    let d = dir.path();
    let over = topomap_robot::CHUNK_LIMIT + (16 << 20);
    let file = |name: &str, bytes: &[u8]| {
        let path = d.join(name);
        std::fs::write(&path, bytes).unwrap();
        s(&path)
    };
    let zstd = zstd_zeros(over);
    assert!(zstd.len() < 100_000, "{} bytes", zstd.len());
    let honest = file("bomb.mcap", &mcap_with_chunk("zstd", &zstd, over));
    let lying = file("lying.mcap", &mcap_with_chunk("zstd", &zstd, 1 << 20));
    let bz2 = bz2_zeros(over);
    let honest_bag = file("bomb.bag", &ros1_with_chunk("bz2", &bz2, over as u32));
    let lying_bag = file("lying.bag", &ros1_with_chunk("bz2", &bz2, 1 << 20));
    // LZ4 frames (ROS 1's roslz4 and MCAP both write them) of zeros, about 250 : 1.
    let lz4 = lz4_zeros(over);
    let lz4_mcap = file("lz4.mcap", &mcap_with_chunk("lz4", &lz4, over));
    let lz4_lying_mcap = file("lz4_lying.mcap", &mcap_with_chunk("lz4", &lz4, 1 << 20));
    let lz4_bag = file("lz4.bag", &ros1_with_chunk("lz4", &lz4, over as u32));
    let lz4_lying_bag = file("lz4_lying.bag", &ros1_with_chunk("lz4", &lz4, 1 << 20));
    let over = over.to_string();
    let lz4_cases = [
        (&lz4_mcap, "lz4.mcap", "more than the"),
        (
            &lz4_lying_mcap,
            "lz4_lying.mcap",
            "expands past the 1048576 bytes",
        ),
        (&lz4_bag, "lz4.bag", "more than the"),
        (
            &lz4_lying_bag,
            "lz4_lying.bag",
            "expands past the 1048576 bytes",
        ),
    ]
    .map(|(input, name, expect)| (input, vec![name, "damaged from byte", "lz4", expect]));
    for (input, expect) in [
        (
            &honest,
            vec!["bomb.mcap", "damaged from byte 41", &over, "more than the"],
        ),
        (
            &lying,
            vec![
                "lying.mcap",
                "damaged from byte 41",
                "expands past the 1048576 bytes",
            ],
        ),
        (
            &honest_bag,
            vec!["bomb.bag", "damaged from byte", &over, "more than the"],
        ),
        (
            &lying_bag,
            vec![
                "lying.bag",
                "damaged from byte",
                "expands past the 1048576 bytes",
            ],
        ),
    ]
    .into_iter()
    .chain(lz4_cases)
    {
        read_past_within(
            run_measured(&["info", input], HANG_LIMIT),
            BOMB_BUDGET_MIB,
            &expect,
        );
    }
}

/// SQLite bags whose `topics` or `messages` is a view (rows without end from `WITH RECURSIVE`, or 900 MB blobs
/// from `zeroblob`) are refused before a query runs.
#[test]
fn sqlite_views_are_refused_quickly_within_a_memory_budget() {
    use common::hostile::run_measured;
    let dir = tempdir();
    let topics = "CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT, type TEXT, serialization_format TEXT); \
                  INSERT INTO topics VALUES (1, '/camera', 'sensor_msgs/msg/Image', 'cdr');";
    let messages = "CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER, timestamp INTEGER, data BLOB);";
    let endless = "WITH RECURSIVE n(i) AS (SELECT 1 UNION ALL SELECT i + 1 FROM n)";
    let weights = s(googlenet_weights());
    let never = s(&dir.path().join("never.map"));
    let cases = [
        (
            "endless_messages.db3",
            format!("{topics} CREATE VIEW messages AS {endless} SELECT i AS id, 1 AS topic_id, i AS timestamp, x'00' AS data FROM n;"),
            "`messages` is a view",
        ),
        (
            "endless_topics.db3",
            format!("{messages} CREATE VIEW topics AS {endless} SELECT i AS id, 't' || i AS name, 'std_msgs/msg/String' AS type, 'cdr' AS serialization_format FROM n;"),
            "`topics` is a view",
        ),
        (
            "zeroblob.db3",
            format!("{topics} CREATE VIEW messages AS SELECT 1 AS id, 1 AS topic_id, 5 AS timestamp, zeroblob(900000000) AS data;"),
            "`messages` is a view",
        ),
    ];
    for (name, sql, expect) in cases {
        let path = dir.path().join(name);
        rusqlite::Connection::open(&path)
            .unwrap()
            .execute_batch(&sql)
            .unwrap();
        let path = s(&path);
        for (args, budget) in [
            (vec!["info", path.as_str()], BOMB_BUDGET_MIB),
            (
                vec!["map", "-i", &path, "--weights", &weights, "-o", &never],
                BOMB_BUDGET_MIB + NETWORK_MIB,
            ),
        ] {
            let m = run_measured(&args, HANG_LIMIT);
            refused_within(m, budget, &[name, expect]);
        }
    }
}

/// FIFOs and devices wherever a file is named: `--weights`, the files a bag's metadata.yaml lists (MCAP and
/// SQLite storage), an image a TUM folder lists when `view` makes its thumbnail. Each is refused at once, naming
/// it, not waited on or read without end; a bag folder listing itself (`.`) is refused the same way.
#[test]
fn special_files_are_refused_not_waited_for() {
    use common::hostile::{mkfifo, run_measured};
    let dir = tempdir();
    let d = dir.path();
    let fifo = d.join("weights.fifo");
    mkfifo(&fifo);
    write(d, "readme.jpg", "a text file with an image's name\n");
    let manifest = s(&write(d, "images.csv", "image,x,y\nreadme.jpg,0,0\n"));
    let bag = |name: &str, storage: &str, file: &str| {
        let bag = d.join(name);
        std::fs::create_dir(&bag).unwrap();
        std::fs::write(
            bag.join("metadata.yaml"),
            format!(
                "rosbag2_bagfile_information:\n  storage_identifier: {storage}\n  relative_file_paths:\n    - {file}\n"
            ),
        )
        .unwrap();
        bag
    };
    let mcap_bag = bag("fifo_mcap", "mcap", "split_0.mcap");
    mkfifo(&mcap_bag.join("split_0.mcap"));
    let db3_bag = bag("fifo_db3", "sqlite3", "split_0.db3");
    mkfifo(&db3_bag.join("split_0.db3"));
    let dot_bag = bag("dot", "mcap", ".");
    let fifo_weights = s(&fifo);
    let (mcap_bag, db3_bag, dot_bag) = (s(&mcap_bag), s(&db3_bag), s(&dot_bag));
    let walk_map = s(&d.join("walk.map"));
    topomap([
        "map",
        "-i",
        &s(&write(d, "walk.csv", WALK)),
        "-o",
        &walk_map,
    ])
    .ok();
    #[rustfmt::skip]
    let cases: Vec<(Vec<&str>, Vec<&str>)> = vec![
        (vec!["extract", "-i", &manifest, "--weights", &fifo_weights, "-o", "f.safetensors"], vec!["weights.fifo", "not a regular file"]),
        (vec!["extract", "-i", &manifest, "--weights", "/dev/zero", "-o", "f.safetensors"], vec!["/dev/zero", "not a regular file"]),
        (vec!["objects", "--map", &walk_map, "--weights", &fifo_weights], vec!["weights.fifo", "not a regular file"]),
        (vec!["info", &mcap_bag], vec!["split_0.mcap", "is a FIFO, not a regular file"]),
        (vec!["info", &db3_bag], vec!["split_0.db3", "is a FIFO, not a regular file"]),
        (vec!["info", &dot_bag], vec!["dot", "is a folder, not a regular file"]),
    ];
    for (args, expect) in cases {
        let m = run_measured(&args, HANG_LIMIT);
        assert!(!m.run.stderr.contains("os error 21): "), "{}", m.run.stderr);
        assert!(
            m.run.stderr.matches("not a regular file").count() == 1,
            "said twice: {}",
            m.run.stderr
        );
        refused_within(m, BOMB_BUDGET_MIB, &expect);
    }

    // A TUM folder mapped from its one image, which is then replaced by a FIFO: `view` makes no thumbnail of it.
    let tum = d.join("tum");
    std::fs::create_dir(&tum).unwrap();
    image::RgbImage::from_pixel(32, 24, image::Rgb([90, 120, 30]))
        .save(tum.join("1.000000.png"))
        .unwrap();
    std::fs::write(
        tum.join("rgb.txt"),
        "# timestamp filename\n1.0 1.000000.png\n",
    )
    .unwrap();
    std::fs::write(
        tum.join("groundtruth.txt"),
        "0.9 0 0 0 0 0 0 1\n1.1 0.2 0 0 0 0 0 1\n",
    )
    .unwrap();
    let (tum, map) = (s(&tum), s(&d.join("tum.map")));
    let weights = s(googlenet_weights());
    topomap(["map", "-i", &tum, "--weights", &weights, "-o", &map]).ok();
    std::fs::remove_file(d.join("tum/1.000000.png")).unwrap();
    mkfifo(&d.join("tum/1.000000.png"));
    let page = s(&d.join("page.html"));
    let m = run_measured(
        &["view", "--map", &map, "-i", &tum, "-o", &page],
        HANG_LIMIT,
    );
    refused_within(
        m,
        BOMB_BUDGET_MIB * 4,
        &["1.000000.png", "not a regular file"],
    );
    assert!(!d.join("page.html").exists());
}

/// A gradient JPEG of 320 × 240, as cameras write them.
fn camera_jpeg() -> Vec<u8> {
    let img = image::RgbImage::from_fn(320, 240, |x, y| {
        image::Rgb([(x * 7 % 251) as u8, (y * 3) as u8, ((x + y) % 200) as u8])
    });
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90)
        .encode_image(&img)
        .unwrap();
    jpeg
}

/// Honest large images are decoded one at a time into their batch's 224 × 224 tensors: eight 6000 × 4000 JPEGs
/// (72 MB each once decoded) at `--batch 8`, from a manifest and from a bag, take at most two decoded images more
/// than one small image does, where a batch held decoded took eight (576 MB).
#[test]
fn a_batch_holds_tensors_not_decoded_images() {
    use common::hostile::run_measured;
    let dir = tempdir();
    let d = dir.path();
    let weights = s(googlenet_weights());
    let out = s(&d.join("f.safetensors"));
    let big = image::RgbImage::from_fn(6000, 4000, |x, y| {
        image::Rgb([(x / 24) as u8, (y / 16) as u8, ((x ^ y) & 0x3F) as u8])
    });
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 40)
        .encode_image(&big)
        .unwrap();
    drop(big);
    std::fs::write(d.join("big.jpg"), &jpeg).unwrap();
    std::fs::write(d.join("small.jpg"), camera_jpeg()).unwrap();
    let rows = |name: &str| -> String { (0..8).map(|i| format!("{name},{i},0\n")).collect() };
    let small = s(&write(
        d,
        "small.csv",
        &format!("image,x,y\n{}", rows("small.jpg")),
    ));
    let manifest = s(&write(
        d,
        "big.csv",
        &format!("image,x,y\n{}", rows("big.jpg")),
    ));
    let bag = d.join("big.mcap");
    common::ros2_bag::write_bag(&bag, 8, &[jpeg]);
    let extract = |input: &str| {
        let args = [
            "extract",
            "-i",
            input,
            "--weights",
            &weights,
            "--batch",
            "8",
            "--threads",
            "2",
        ];
        let m = run_measured(&[&args[..], &["-o", &out]].concat(), HANG_LIMIT);
        assert_eq!(m.run.code, 0, "{input}: {}", m.run.stderr);
        std::fs::remove_file(&out).unwrap();
        m.peak_mib
    };
    let baseline = extract(&small);
    let decoded_mib = 6000 * 4000 * 3 / (1 << 20);
    for input in [manifest, s(&bag)] {
        let peak = extract(&input);
        eprintln!("{input}: peak {peak} MiB, one small image {baseline} MiB");
        assert!(
            peak < baseline + 2 * decoded_mib + 32,
            "{input}: {peak} MiB, one small image took {baseline} MiB"
        );
    }
}

/// Images that declare more pixels than any camera frame are refused from their header, before a pixel is
/// decoded; JPEGs whose data ends before the rows their header declares (cut, then closed by an end marker; a
/// height patched up) are refused as truncated, or skipped under `--skip-bad`, never decoded to grey rows.
#[test]
fn huge_and_truncated_images_are_refused_or_skipped() {
    use common::hostile::run_measured;
    use image::ImageEncoder as _;
    let dir = tempdir();
    let d = dir.path();
    let weights = s(googlenet_weights());
    let out = s(&d.join("f.safetensors"));
    let jpeg = camera_jpeg();
    std::fs::write(d.join("good.jpg"), &jpeg).unwrap();
    let mut cut = jpeg[..jpeg.len() / 2].to_vec();
    cut.extend([0xFF, 0xD9]);
    std::fs::write(d.join("cut.jpg"), &cut).unwrap();
    let mut taller = jpeg.clone();
    let sof = taller
        .windows(2)
        .position(|w| w == [0xFF, 0xC0])
        .expect("a baseline JPEG");
    taller[sof + 5..sof + 7].copy_from_slice(&480u16.to_be_bytes());
    std::fs::write(d.join("taller.jpg"), &taller).unwrap();
    // 12000 × 12000 grey: 144 MB of pixels in 200 KB of PNG, 432 MB once decoded to RGB.
    let huge = image::GrayImage::new(12_000, 12_000);
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new_with_quality(
        &mut png,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::NoFilter,
    )
    .write_image(huge.as_raw(), 12_000, 12_000, image::ExtendedColorType::L8)
    .unwrap();
    drop(huge);
    std::fs::write(d.join("huge.png"), &png).unwrap();
    let manifest = |name: &str, images: &[&str]| {
        let rows: String = images
            .iter()
            .enumerate()
            .map(|(i, f)| format!("{f},{i},0\n"))
            .collect();
        s(&write(d, name, &format!("image,x,y\n{rows}")))
    };
    let extract = |input: &str| {
        run_measured(
            &["extract", "-i", input, "--weights", &weights, "-o", &out],
            HANG_LIMIT,
        )
    };
    let baseline = extract(&manifest("good.csv", &["good.jpg"]));
    assert_eq!(baseline.run.code, 0, "{}", baseline.run.stderr);
    std::fs::remove_file(&out).unwrap();
    let budget = baseline.peak_mib + 64;
    for (image, expect) in [
        (
            "huge.png",
            vec!["huge.png", "12000 × 12000 pixels", "more than the 67108864"],
        ),
        ("cut.jpg", vec!["cut.jpg", "truncated"]),
        (
            "taller.jpg",
            vec!["taller.jpg", "truncated", "before the last row"],
        ),
    ] {
        let m = extract(&manifest(&format!("{image}.csv"), &[image]));
        refused_within(m, budget, &expect);
    }
    // Under --skip-bad the bad ones are passed over and counted; the good one is extracted.
    let all = manifest(
        "all.csv",
        &["good.jpg", "cut.jpg", "taller.jpg", "huge.png"],
    );
    let run = topomap([
        "extract",
        "-i",
        &all,
        "--weights",
        &weights,
        "--skip-bad",
        "-o",
        &out,
    ]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(run.stderr.contains('3'), "{}", run.stderr);
    let frames = topomap_io::features::load(Path::new(&out)).unwrap();
    assert_eq!(frames.images, ["good.jpg"]);
}

/// `view` of an image 1 pixel wide and 100000 tall (a PNG of a few hundred bytes): its thumbnail is bounded
/// (at most 96 × 384) and so is the memory making it takes, where a 96 × 9600000 thumbnail took 2.7 GB.
#[test]
fn a_thumbnail_of_a_needle_image_is_bounded() {
    use common::hostile::run_measured;
    let dir = tempdir();
    let d = dir.path();
    {
        use image::codecs::png::{CompressionType, FilterType, PngEncoder};
        let needle = image::RgbImage::from_pixel(1, 100_000, image::Rgb([200, 30, 30]));
        let file = std::fs::File::create(d.join("needle.png")).unwrap();
        let png = PngEncoder::new_with_quality(file, CompressionType::Best, FilterType::NoFilter);
        needle.write_with_encoder(png).unwrap();
    }
    assert!(std::fs::metadata(d.join("needle.png")).unwrap().len() < 50_000);
    let manifest = s(&write(d, "needle.csv", "image,x,y\nneedle.png,0,0\n"));
    let map = s(&d.join("needle.map"));
    let weights = s(googlenet_weights());
    topomap(["map", "-i", &manifest, "--weights", &weights, "-o", &map]).ok();
    let page = d.join("page.html");
    let m = run_measured(
        &["view", "--map", &map, "-i", &manifest, "-o", &s(&page)],
        HANG_LIMIT,
    );
    assert_eq!(m.run.code, 0, "{}", m.run.stderr);
    assert!(m.peak_mib < 200, "view took {} MiB", m.peak_mib);
    let html = std::fs::read_to_string(&page).unwrap();
    assert!(html.contains("data:image/jpeg;base64,"));
}

/// An MCAP whose Statistics record claims 2^64 - 1 messages on each channel: `info` counts the messages, which
/// the file can hold far fewer of, instead of printing the claim.
#[test]
fn info_counts_frames_when_the_statistics_claim_more_than_the_file_holds() {
    let fixture = common::workspace().join("robot/tests/fixtures/ros2_mcap/ros2_mcap.mcap");
    let mut bytes = std::fs::read(&fixture).unwrap();
    let frames = |path: &Path| {
        let text = topomap(["info", &s(path), "--json", "--image-topic", "/camera/rgb"]).ok();
        let info: serde_json::Value = serde_json::from_str(&text).unwrap();
        info["frames"].as_u64().expect("a frame count")
    };
    let honest = frames(&fixture);
    // Footer: opcode, length, summary_start, …; then the Statistics record among the summary's.
    let footer = bytes.len() - 8 - 29;
    let mut at = u64::from_le_bytes(bytes[footer + 9..footer + 17].try_into().unwrap()) as usize;
    let mut patched = 0;
    while at < footer {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        if bytes[at] == 0x0B {
            // message_count .. message_end_time take 42 bytes, then the map's byte length and its entries.
            let map = at + 9 + 42;
            let map_len = u32::from_le_bytes(bytes[map..map + 4].try_into().unwrap()) as usize;
            for entry in (map + 4..map + 4 + map_len).step_by(10) {
                bytes[entry + 2..entry + 10].copy_from_slice(&u64::MAX.to_le_bytes());
                patched += 1;
            }
        }
        at += 9 + len;
    }
    assert!(patched > 0, "no channel counts in the fixture's statistics");
    let dir = tempdir();
    let lying = dir.path().join("lying.mcap");
    std::fs::write(&lying, &bytes).unwrap();
    assert_eq!(frames(&lying), honest);
}

/// Strings from files reach the terminal with their control characters escaped, as error messages quote
/// them: a bag's topic named with an ANSI clear-screen, an OSC window title and a carriage return, in `info`'s
/// text and in `info --json` (JSON escapes it), and a file name with escapes in an error line.
#[test]
fn strings_from_files_reach_the_terminal_with_control_characters_escaped() {
    let dir = tempdir();
    let d = dir.path();
    let topic = "/cam\x1b[2J\x1b]0;owned\x07\rera";
    let bag_path = d.join("escapes.mcap");
    {
        let file = std::io::BufWriter::new(std::fs::File::create(&bag_path).unwrap());
        let mut bag = mcap::Writer::with_options(
            file,
            mcap::WriteOptions::new().compression(None).profile("ros2"),
        )
        .unwrap();
        let schema = bag
            .add_schema("std_msgs/msg/String", "ros2msg", b"")
            .unwrap();
        let channel = bag
            .add_channel(schema, topic, "cdr", &Default::default())
            .unwrap();
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: 0,
            log_time: 1,
            publish_time: 1,
        };
        bag.write_to_known_channel(&header, &[0, 1, 0, 0, 1, 0, 0, 0, 0])
            .unwrap();
        bag.finish().unwrap();
    }
    let bag = s(&bag_path);
    let text = topomap(["info", &bag]).ok();
    assert!(
        text.contains(r"/cam\u{1b}[2J\u{1b}]0;owned\u{7}\rera"),
        "{text}"
    );
    assert!(!text.contains(['\x1b', '\x07', '\r']), "{text:?}");
    let json = topomap(["info", "--json", &bag]).ok();
    assert!(json.contains(r"/cam\u001b[2J"), "{json}");
    assert!(!json.contains(['\x1b', '\x07', '\r']), "{json:?}");

    let missing = s(&d.join("\x1b[31mred\x1b[0m.csv"));
    let run = topomap(["map", "-i", &missing, "-o", &s(&d.join("a.map"))]);
    let msg = run.bad_input(&["red", r"\u{1b}[31m"]);
    assert!(!msg.contains('\x1b'), "{msg:?}");
}

/// The command an unfinished feature file's error suggests is quoted as a POSIX shell reads it: a dataset
/// path with a space, a `;` and a `'`, and a feature file with a space, come back from `sh -c` as the words
/// they are, and nothing of the path runs.
#[test]
fn the_command_that_finishes_an_extraction_is_quoted_for_the_shell() {
    let dir = tempdir();
    let d = dir.path();
    let input = "x y.bag; touch pwned; echo it's";
    let frames = topomap_io::frames::read_table(&write(d, "walk.csv", WALK)).unwrap();
    let features = d.join("half done.safetensors");
    let partial = topomap_io::features::Partial {
        input: input.to_string(),
        items: 12,
        reached: 6,
    };
    topomap_io::features::save_partial(&frames, Some(&partial), &features).unwrap();
    let msg = topomap(["map", "-i", &s(&features), "-o", &s(&d.join("a.map"))]).bad_input(&[
        "an unfinished extraction",
        "finish it with: topomap extract",
    ]);
    let command = msg.split_once("finish it with: ").unwrap().1;
    // `topomap` as a shell function that prints the words it was given, one a line.
    let out = std::process::Command::new("sh")
        .arg("-c")
        .arg(format!("topomap() {{ printf '%s\\n' \"$@\"; }}; {command}"))
        .current_dir(d)
        .output()
        .unwrap();
    assert!(out.status.success(), "{command}");
    let words: Vec<String> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect();
    let path = s(&features);
    assert_eq!(
        words,
        ["extract", "--input", input, "--resume", &path, "--output", &path],
        "{command}"
    );
    assert!(!d.join("pwned").exists(), "{command}");
}
