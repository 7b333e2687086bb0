//! One object from a robot's frames to a semantic map: GoogLeNet features of each image, the mapping step of
//! Eqs. (1)–(6), localization by Eqs. (7)–(10) and the objects around a node.
//!
//! The localizer is kept current as frames arrive: each push refreshes only the nodes the step inserted or
//! consolidated ([`Step::consolidated`]), so localizing after every push does not rebuild it.

use std::path::Path;

use image::RgbImage;
use topomap_classifier::imagenet::imagenet_class_names;
use topomap_classifier::objects::{softmax, top_classes};
use topomap_io::mapfile;
use topomap_io::provenance::Provenance;
use topomap_mapper::{Localizer, Map, Params, Step, DEFAULT_SLOPE};
use topomap_model::Extractor;

use crate::Error;

/// A map being built from a robot's images, with the network that makes their features.
#[derive(Debug)]
pub struct Pipeline {
    extractor: Extractor,
    map: Map,
    localizer: Localizer,
}

impl Pipeline {
    /// An empty map over 2-D positions (metres) with `params`, fed by `extractor`.
    pub fn new(extractor: Extractor, params: Params) -> Result<Self, Error> {
        Self::with_dims(extractor, params, 2)
    }

    /// An empty map over `dims`-D positions (2 or 3).
    pub fn with_dims(extractor: Extractor, params: Params, dims: usize) -> Result<Self, Error> {
        let map = Map::new(params, dims, extractor.dim())?;
        Self::from_map(extractor, map)
    }

    pub(crate) fn from_map(extractor: Extractor, map: Map) -> Result<Self, Error> {
        let localizer = Localizer::new(&map, DEFAULT_SLOPE)?;
        Ok(Self {
            extractor,
            map,
            localizer,
        })
    }

    /// One frame: the features of `image` (any size; torchvision's eval transform, then GoogLeNet), then
    /// [`Pipeline::push_features`].
    pub fn push_image(&mut self, image: &RgbImage, position: &[f64]) -> Result<Step, Error> {
        let v = self.features_of(image)?;
        self.push_features(&v, position)
    }

    /// One frame given its features `v` (the extractor's dimension) and capture position: the mapping step of
    /// Eqs. (1)–(6).
    pub fn push_features(&mut self, v: &[f32], position: &[f64]) -> Result<Step, Error> {
        let step = self.map.step(position, v)?;
        self.localizer.refresh(&self.map, &step.consolidated);
        Ok(step)
    }

    /// The `k` nodes where `image` was most probably taken, as (node, activation), best first: Eqs. (7)–(10)
    /// with the default slope.
    pub fn localize_image(&self, image: &RgbImage, k: usize) -> Result<Vec<(usize, f32)>, Error> {
        let v = self.features_of(image)?;
        self.localize_features(&v, k)
    }

    /// [`Pipeline::localize_image`] for features `v`.
    pub fn localize_features(&self, v: &[f32], k: usize) -> Result<Vec<(usize, f32)>, Error> {
        Ok(self
            .localizer
            .top_k(v, k)?
            .pop()
            .expect("one query gives one row"))
    }

    /// The `k` most probable ImageNet classes around node `j`: its consolidated features c_j through
    /// GoogLeNet's fc layer and a softmax over the 1000 classes, most probable first (ties to the lower class
    /// index).
    pub fn node_objects(&self, j: usize, k: usize) -> Result<Vec<(String, f32)>, Error> {
        if j >= self.map.len() {
            return Err(Error::NoSuchNode {
                node: j,
                nodes: self.map.len(),
            });
        }
        let logits = self.extractor.logits_of_features(self.map.node(j).c)?;
        let names = imagenet_class_names();
        Ok(top_classes(&softmax(&logits), k)
            .into_iter()
            .map(|(i, p)| (names[i].to_string(), p))
            .collect())
    }

    /// Writes the map to `path` atomically: exactly the file `topomap map` writes.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), Error> {
        let extras = mapfile::Extras {
            provenance: Some(Provenance::of_extractor(&self.extractor)),
            checkpoint: None,
        };
        mapfile::save_with(&self.map, &extras, path.as_ref()).map_err(Error::File)
    }

    /// Reads a map file written by [`Pipeline::save`] or `topomap map`, to go on with `extractor`. A map whose
    /// features another extractor made (other weights, or a feature table), or of another feature dimension,
    /// is refused; a map that does not record what made its features is taken on trust.
    pub fn load(path: impl AsRef<Path>, extractor: Extractor) -> Result<Self, Error> {
        let path = path.as_ref();
        let (map, extras) = mapfile::load_with(path).map_err(Error::File)?;
        topomap_io::provenance::check_same(
            &path.display().to_string(),
            extras.provenance.as_ref(),
            "the extractor",
            Some(&Provenance::of_extractor(&extractor)),
        )
        .map_err(Error::File)?;
        if map.feature_dims() != extractor.dim() {
            return Err(Error::Extractor {
                path: path.display().to_string(),
                map: map.feature_dims(),
                extractor: extractor.dim(),
            });
        }
        Self::from_map(extractor, map)
    }

    /// The map.
    pub fn map(&self) -> &Map {
        &self.map
    }

    /// The network that makes the features.
    pub fn extractor(&self) -> &Extractor {
        &self.extractor
    }

    /// The features of one image on all of rayon's threads: the same bits as `topomap extract` gives it in any
    /// batch, so a map pushed image by image equals the one the command line builds.
    fn features_of(&self, image: &RgbImage) -> Result<Vec<f32>, Error> {
        Ok(self.extractor.features_of_image(image)?)
    }
}
