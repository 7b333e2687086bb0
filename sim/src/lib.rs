//! `topomap demo`'s built-in world: a procedural, seeded office building, the robot's runs through it, and
//! camera images ray-cast from every pose, written as COLD sequences so that every command reads them.
#![deny(missing_docs)]

use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{Context, Result};

/// Ray-cast camera images of the building.
pub mod render;
/// The floor plan, the furniture and the runs.
pub mod world;

use world::{Run, World};

/// JPEG quality of the rendered frames.
const JPEG_QUALITY: u8 = 90;

/// Writes every run as a COLD sequence folder `dir/<run>/` (`std_cam/*.jpeg` and `localization/places.lst`),
/// rendering on `threads` threads.
pub fn write_world(world: &World, runs: &[Run], dir: &Path, threads: usize) -> Result<()> {
    let total: usize = runs.iter().map(|r| r.poses.len()).sum();
    let bar = topomap_io::progress::bar(total as u64, "rendering");
    for run in runs {
        let seq = dir.join(&run.name);
        let cam = seq.join("std_cam");
        std::fs::create_dir_all(&cam).with_context(|| format!("creating {}", cam.display()))?;
        std::fs::create_dir_all(seq.join("localization"))?;
        let next = AtomicUsize::new(0);
        std::thread::scope(|scope| -> Result<()> {
            let workers: Vec<_> = (0..threads.max(1))
                .map(|_| {
                    scope.spawn(|| -> Result<()> {
                        loop {
                            let k = next.fetch_add(1, Ordering::Relaxed);
                            let Some(pose) = run.poses.get(k) else {
                                return Ok(());
                            };
                            let img = render::render(world, pose, run.lighting, frame_key(run, k));
                            let path = cam.join(pose.file_name());
                            let file = std::fs::File::create(&path)
                                .with_context(|| format!("creating {}", path.display()))?;
                            let mut out = std::io::BufWriter::new(file);
                            image::codecs::jpeg::JpegEncoder::new_with_quality(
                                &mut out,
                                JPEG_QUALITY,
                            )
                            .encode_image(&img)
                            .with_context(|| format!("writing {}", path.display()))?;
                            out.flush()
                                .with_context(|| format!("writing {}", path.display()))?;
                            bar.inc(1);
                        }
                    })
                })
                .collect();
            for w in workers {
                w.join().expect("a render thread panicked")?;
            }
            Ok(())
        })?;
        let places: String = run
            .poses
            .iter()
            .zip(&run.rooms)
            .map(|(p, room)| format!("{} {room}\n", p.file_name()))
            .collect();
        std::fs::write(seq.join("localization/places.lst"), places)?;
    }
    bar.finish_and_clear();
    Ok(())
}

/// The sensor-noise key of frame `k` of `run`: differs between runs and frames.
fn frame_key(run: &Run, k: usize) -> u64 {
    let name = run
        .name
        .bytes()
        .fold(0u64, |h, b| world::mix(h ^ u64::from(b)));
    name ^ world::mix(k as u64)
}
