//! The fast path's gemm kernels as a shared library (`topomap_probe_*`, see
//! `topomap_model::fast::emulation`), which `check_kernels.py` runs on an emulated CPU.

pub use topomap_model::fast::emulation::*;
