//! The 1000 ImageNet class names, in the index order of GoogLeNet's classification layer, and lookup by name.
//!
//! `imagenet_classes.txt` is torchvision's `_IMAGENET_CATEGORIES` (torchvision/models/_meta.py, torchvision
//! 0.29.2), the names its pretrained GoogLeNet is labelled with, written one per line by
//! `classifier/scripts/imagenet_classes.py`. torchvision made the names unique (the two "crane"s are "crane" and
//! "crane bird"), so a name identifies one index.

use std::sync::OnceLock;

use crate::Error;

/// Number of ImageNet classes (the networks' own constant).
pub use topomap_model::NUM_CLASSES;

const NAMES_TXT: &str = include_str!("imagenet_classes.txt");

/// The 1000 class names; `imagenet_class_names()[i]` is the label of logit `i`.
pub fn imagenet_class_names() -> &'static [&'static str] {
    static NAMES: OnceLock<Vec<&'static str>> = OnceLock::new();
    NAMES.get_or_init(|| {
        let names: Vec<&str> = NAMES_TXT.lines().collect();
        assert_eq!(
            names.len(),
            NUM_CLASSES,
            "imagenet_classes.txt must hold 1000 names"
        );
        names
    })
}

/// Index of a class by its torchvision name, ignoring case and treating `_` as a space
/// (`"Soap_Dispenser"` finds `"soap dispenser"`).
pub fn class_index(name: &str) -> Option<usize> {
    let wanted = normalize(name);
    imagenet_class_names()
        .iter()
        .position(|candidate| normalize(candidate) == wanted)
}

/// Indices of several classes by name, in the order given; an unknown name is an error that lists the names
/// that look like it.
pub fn resolve_classes<S: AsRef<str>>(names: &[S]) -> Result<Vec<usize>, Error> {
    names
        .iter()
        .map(|name| {
            let name = name.as_ref();
            class_index(name).ok_or_else(|| Error::UnknownImageNetClass {
                name: name.to_string(),
                near: near_matches(name),
            })
        })
        .collect()
}

/// The paper's 13 object classes (its object experiment), in the paper's order.
pub const PAPER_OBJECTS: [&str; 13] = [
    "washbasin",
    "soap dispenser",
    "toilet seat",
    "photocopier",
    "monitor",
    "desktop computer",
    "desk",
    "dining table",
    "barber chair",
    "microwave",
    "stove",
    "dishwasher",
    "toaster",
];

/// ImageNet indices of [`PAPER_OBJECTS`], in the same order (a test holds them to the names).
pub const PAPER_OBJECT_INDICES: [usize; 13] = [
    896, // washbasin
    804, // soap dispenser
    861, // toilet seat
    713, // photocopier
    664, // monitor
    527, // desktop computer
    526, // desk
    532, // dining table
    423, // barber chair
    651, // microwave
    827, // stove
    534, // dishwasher
    859, // toaster
];

fn normalize(name: &str) -> String {
    name.trim().to_lowercase().replace('_', " ")
}

/// Up to five class names containing `name`, contained in it, or within edit distance 2 of it, closest first.
fn near_matches(name: &str) -> Vec<String> {
    let wanted = normalize(name);
    if wanted.is_empty() {
        return Vec::new();
    }
    let mut scored: Vec<(usize, usize)> = imagenet_class_names()
        .iter()
        .enumerate()
        .filter_map(|(index, candidate)| {
            let candidate = normalize(candidate);
            let distance = edit_distance(&wanted, &candidate);
            let related =
                distance <= 2 || candidate.contains(&wanted) || wanted.contains(&candidate);
            related.then_some((distance, index))
        })
        .collect();
    scored.sort_unstable();
    scored
        .into_iter()
        .take(5)
        .map(|(_, index)| imagenet_class_names()[index].to_string())
        .collect()
}

/// Levenshtein distance over chars.
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut previous: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut current = vec![i + 1; b.len() + 1];
        for (j, &cb) in b.iter().enumerate() {
            let substitute = previous[j] + usize::from(ca != cb);
            current[j + 1] = substitute.min(previous[j + 1] + 1).min(current[j] + 1);
        }
        previous = current;
    }
    previous[b.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_torchvisions_in_order() {
        let names = imagenet_class_names();
        assert_eq!(names.len(), NUM_CLASSES);
        assert_eq!(names[0], "tench");
        assert_eq!(names[1], "goldfish");
        assert_eq!(names[999], "toilet tissue");
        let unique: std::collections::BTreeSet<_> = names.iter().collect();
        assert_eq!(unique.len(), NUM_CLASSES);
    }

    #[test]
    fn paper_objects_resolve_to_their_documented_indices() {
        let resolved = resolve_classes(&PAPER_OBJECTS).unwrap();
        assert_eq!(resolved, PAPER_OBJECT_INDICES);
    }

    #[test]
    fn lookup_ignores_case_and_underscores() {
        assert_eq!(class_index("Soap_Dispenser"), Some(804));
        assert_eq!(class_index("  desk "), Some(526));
        assert_eq!(class_index("tench"), Some(0));
        assert_eq!(class_index("desktop"), None);
    }

    #[test]
    fn unknown_name_suggests_near_matches() {
        // The COLD object columns spell it "eletric_fan".
        let err = resolve_classes(&["eletric_fan"]).unwrap_err();
        match &err {
            Error::UnknownImageNetClass { name, near } => {
                assert_eq!(name, "eletric_fan");
                assert_eq!(near.first().map(String::as_str), Some("electric fan"));
            }
            other => panic!("unexpected error {other}"),
        }
        assert!(
            err.to_string().contains("did you mean electric fan"),
            "{err}"
        );
    }

    #[test]
    fn edit_distance_by_hand() {
        assert_eq!(edit_distance("kitten", "sitting"), 3);
        assert_eq!(edit_distance("", "abc"), 3);
        assert_eq!(edit_distance("desk", "desk"), 0);
    }
}
