//! Camera images of the demo building: a ray-cast pinhole camera, one ray per image column.
//!
//! ```text
//! column c, image width W, focal length f = (W/2) / tan(FOV/2):
//!   ray angle      θ_c = heading + atan((W/2 − c − ½) / f)            (left of centre = counter-clockwise)
//!   hit distance   t along the unit ray, depth p = t cos(θ_c − heading) (no fish-eye)
//!   image row of height z at depth p:   r(z) = H/2 − f (z − h_cam) / p
//!   floor / ceiling at row r:           p = f h_cam / (r + ½ − H/2),   p = f (h_wall − h_cam) / (H/2 − r − ½)
//! ```
//!
//! Each column draws the floor and ceiling, then the nearest wall, then the furniture in front of it from far
//! to near (a painter's algorithm), so a desk hides the wall behind it and a monitor sits on the desk. Surfaces
//! are procedural textures (tiles, windows, shelves of books, screens) keyed to world coordinates, shaded by the
//! face's orientation and distance, lit by the run's lighting, with a little per-pixel sensor noise.

use image::{Rgb, RgbImage};

use super::world::{mix, Face, Lighting, Object, Place, Pose, Surface, World, WALL_HEIGHT};

/// Image width in pixels.
pub const WIDTH: u32 = 320;
/// Image height in pixels.
pub const HEIGHT: u32 = 240;
/// Horizontal field of view (COLD's standard camera saw about this much).
const FOV_DEGREES: f64 = 65.0;
/// Camera height above the floor, in metres.
const CAMERA_HEIGHT: f64 = 1.0;

type Colour = [f64; 3];

/// The image the camera sees at `pose` under `lighting`; `frame` keys the sensor noise.
pub fn render(world: &World, pose: &Pose, lighting: Lighting, frame: u64) -> RgbImage {
    let (w, h) = (WIDTH as usize, HEIGHT as usize);
    let f = (w as f64 / 2.0) / (FOV_DEGREES.to_radians() / 2.0).tan();
    let horizon = h as f64 / 2.0;
    let origin = [pose.x, pose.y];
    let mut img = RgbImage::new(WIDTH, HEIGHT);
    let mut hits: Vec<(f64, f64, &Face)> = Vec::new();
    for c in 0..w {
        let off = ((w as f64 / 2.0 - c as f64 - 0.5) / f).atan();
        let (sin, cos) = (pose.heading + off).sin_cos();
        let dir = [cos, sin];
        hits.clear();
        hits.extend(
            world
                .faces
                .iter()
                .filter_map(|face| intersect(origin, dir, face).map(|(t, u)| (t, u, face))),
        );
        let wall = hits
            .iter()
            .filter(|h| h.2.opaque)
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .copied();
        let far = wall.map_or(f64::INFINITY, |w| w.0);
        let mut column = vec![[0.0; 3]; h];
        // Floor and ceiling everywhere; the wall and furniture cover them where they stand.
        for (r, px) in column.iter_mut().enumerate() {
            let y = r as f64 + 0.5;
            let (depth, floor) = if y > horizon {
                (f * CAMERA_HEIGHT / (y - horizon), true)
            } else {
                (f * (WALL_HEIGHT - CAMERA_HEIGHT) / (horizon - y), false)
            };
            let t = depth / off.cos();
            let p = [origin[0] + dir[0] * t, origin[1] + dir[1] * t];
            let base = if floor {
                floor_colour(world, p)
            } else {
                ceiling_colour(p, lighting)
            };
            *px = shade(base, depth, 1.0, lighting, false);
        }
        let draw = |t: f64, u: f64, face: &Face, column: &mut Vec<Colour>| {
            let depth = t * off.cos();
            let row = |z: f64| horizon - f * (z - CAMERA_HEIGHT) / depth;
            let (top, bottom) = (row(face.z1), row(face.z0));
            let r0 = top.max(0.0).round() as usize;
            let r1 = (bottom.min(h as f64).round() as usize).min(h);
            let along_x = (face.b[1] - face.a[1]).abs() < 1e-9;
            // World coordinate along the face, so patterns line up across the pieces of a split wall.
            let across = if along_x {
                face.a[0] + u * (face.b[0] - face.a[0])
            } else {
                face.a[1] + u * (face.b[1] - face.a[1])
            };
            let side = if along_x { 1.0 } else { 0.8 };
            for (r, px) in column.iter_mut().enumerate().take(r1).skip(r0) {
                let z = CAMERA_HEIGHT + (horizon - (r as f64 + 0.5)) * depth / f;
                let (base, glow) = surface_colour(world, face, across, z, lighting);
                *px = shade(base, depth, side, lighting, glow);
            }
        };
        if let Some((t, u, face)) = wall {
            draw(t, u, face, &mut column);
        }
        let mut near: Vec<&(f64, f64, &Face)> =
            hits.iter().filter(|h| !h.2.opaque && h.0 < far).collect();
        near.sort_by(|a, b| b.0.total_cmp(&a.0));
        for &&(t, u, face) in &near {
            draw(t, u, face, &mut column);
        }
        for (r, px) in column.iter().enumerate() {
            let noise = |k: u64| {
                let n = mix(world.seed ^ mix(frame ^ mix((r * w + c) as u64 * 3 + k)));
                (n >> 56) as f64 / 255.0 * 8.0 - 4.0
            };
            let rgb = [0, 1, 2].map(|k| (px[k] + noise(k as u64)).round().clamp(0.0, 255.0) as u8);
            img.put_pixel(c as u32, r as u32, Rgb(rgb));
        }
    }
    img
}

/// Where the ray from `o` along the unit vector `d` meets the face: (distance, position along a–b in [0, 1]).
fn intersect(o: [f64; 2], d: [f64; 2], face: &Face) -> Option<(f64, f64)> {
    let e = [face.b[0] - face.a[0], face.b[1] - face.a[1]];
    let denom = d[0] * e[1] - d[1] * e[0];
    if denom.abs() < 1e-12 {
        return None;
    }
    let wv = [face.a[0] - o[0], face.a[1] - o[1]];
    let t = (wv[0] * e[1] - wv[1] * e[0]) / denom;
    let u = (wv[0] * d[1] - wv[1] * d[0]) / denom;
    (t > 1e-6 && (0.0..=1.0).contains(&u)).then_some((t, u))
}

/// Light, orientation and distance: far surfaces fade towards the dark, side faces are dimmer. `glow`
/// surfaces (lamps, screens) shine by themselves.
fn shade(base: Colour, depth: f64, side: f64, lighting: Lighting, glow: bool) -> Colour {
    if glow {
        return base;
    }
    let (gain, tint) = match lighting {
        Lighting::Cloudy => (1.0, [1.0, 1.0, 1.0]),
        Lighting::Night => (0.6, [1.05, 0.95, 0.78]),
    };
    let fog = 1.0 / (1.0 + 0.07 * depth);
    [0, 1, 2].map(|k| base[k] * gain * tint[k] * side * (0.35 + 0.65 * fog))
}

/// A hash-based grain in [0, 1) on a grid of cells, so textures are not flat.
fn grain(seed: u64, a: f64, b: f64, cell: f64) -> f64 {
    let (i, j) = ((a / cell).floor() as i64, (b / cell).floor() as i64);
    (mix(seed ^ mix(i as u64 ^ mix(j as u64))) >> 11) as f64 / (1u64 << 53) as f64
}

fn scale(c: Colour, k: f64) -> Colour {
    c.map(|v| v * k)
}

/// A grid of tiles with grout lines: `grout` where a coordinate is within `line` of a tile edge.
fn tiles(a: f64, b: f64, size: f64, line: f64, tile: Colour, grout: Colour) -> Colour {
    let near = |v: f64| {
        let m = v.rem_euclid(size);
        m < line || m > size - line
    };
    if near(a) || near(b) {
        grout
    } else {
        tile
    }
}

fn floor_colour(world: &World, p: [f64; 2]) -> Colour {
    let place = world.room_at(p).map_or(Place::Corridor, |r| r.place);
    let g = grain(world.seed, p[0], p[1], 0.05) * 14.0;
    let tint = world.tints[place.index()];
    let c = match place {
        Place::Corridor => {
            // Linoleum with a darker stripe along each side.
            let edge = (p[1] - 4.0).min(6.2 - p[1]);
            if edge < 0.35 {
                [120.0, 118.0, 112.0]
            } else {
                [165.0, 160.0, 150.0]
            }
        }
        Place::OnePersonOffice | Place::TwoPersonOffice => [95.0, 90.0, 125.0],
        Place::Kitchen => {
            let check = ((p[0] / 0.4).floor() + (p[1] / 0.4).floor()).rem_euclid(2.0) == 0.0;
            if check {
                [220.0, 215.0, 200.0]
            } else {
                [150.0, 70.0, 55.0]
            }
        }
        Place::Bathroom => tiles(
            p[0],
            p[1],
            0.2,
            0.012,
            [200.0, 210.0, 215.0],
            [120.0, 125.0, 130.0],
        ),
        Place::PrinterArea => [125.0, 125.0, 120.0],
    };
    [0, 1, 2].map(|k| c[k] * tint[k] + g)
}

fn ceiling_colour(p: [f64; 2], lighting: Lighting) -> Colour {
    // Lamps in a 2.4 m grid; acoustic panels of 0.6 m between them.
    let (lx, ly) = (p[0].rem_euclid(2.4), p[1].rem_euclid(2.4));
    if (1.0..1.6).contains(&lx) && (1.0..1.3).contains(&ly) {
        return match lighting {
            Lighting::Cloudy => [245.0, 245.0, 235.0],
            Lighting::Night => [255.0, 240.0, 200.0],
        };
    }
    tiles(
        p[0],
        p[1],
        0.6,
        0.01,
        [225.0, 225.0, 222.0],
        [170.0, 170.0, 168.0],
    )
}

/// The colour of a face at (along, z) and whether it glows.
fn surface_colour(
    world: &World,
    face: &Face,
    u: f64,
    z: f64,
    lighting: Lighting,
) -> (Colour, bool) {
    let g = grain(world.seed, u, z, 0.04) * 10.0 - 5.0;
    let plain = |c: Colour| (c.map(|v| v + g), false);
    match face.surface {
        Surface::Jamb => plain([200.0, 190.0, 170.0]),
        Surface::Wall { place, exterior } => {
            let (c, glow) = wall_colour(place, exterior, u, z, lighting);
            let t = world.tints[place.index()];
            ([0, 1, 2].map(|k| c[k] * t[k] + g), glow)
        }
        Surface::Object(kind) => object_colour(kind, u, z, g, world.seed),
    }
}

fn window(u: f64, z: f64, lighting: Lighting) -> Option<(Colour, bool)> {
    let m = u.rem_euclid(1.6);
    if !(0.9..2.2).contains(&z) || !(0.3..1.4).contains(&m) {
        return None;
    }
    let frame =
        !(0.36..=1.34).contains(&m) || !(0.96..2.14).contains(&z) || (0.82..0.88).contains(&m);
    Some(if frame {
        ([235.0, 235.0, 235.0], false)
    } else {
        match lighting {
            // Overcast sky, brighter towards the top.
            Lighting::Cloudy => (
                [175.0 + 20.0 * (z - 0.9), 195.0 + 20.0 * (z - 0.9), 215.0],
                true,
            ),
            Lighting::Night => ([18.0, 22.0, 40.0], true),
        }
    })
}

fn wall_colour(place: Place, exterior: bool, u: f64, z: f64, lighting: Lighting) -> (Colour, bool) {
    if exterior {
        if let Some(w) = window(u, z, lighting) {
            return w;
        }
    }
    if z < 0.1 {
        return ([80.0, 75.0, 70.0], false); // skirting
    }
    let c = match place {
        Place::Corridor => {
            // Closed office doors every 5 m, a notice board between them, a hand rail.
            let m = u.rem_euclid(5.0);
            if (1.2..2.1).contains(&m) && z < 2.05 && !exterior {
                if (1.9..2.0).contains(&m) && (0.95..1.05).contains(&z) {
                    [60.0, 60.0, 60.0]
                } else {
                    [140.0, 95.0, 60.0]
                }
            } else if (3.2..4.0).contains(&m) && (1.2..1.8).contains(&z) && !exterior {
                [170.0, 130.0, 80.0]
            } else if (0.9..0.95).contains(&z) {
                [110.0, 110.0, 115.0]
            } else {
                [205.0, 205.0, 198.0]
            }
        }
        Place::OnePersonOffice => [228.0, 212.0, 170.0],
        Place::TwoPersonOffice => {
            // A whiteboard on the inner walls.
            let m = u.rem_euclid(6.0);
            if !exterior && (2.0..3.8).contains(&m) && (1.0..1.9).contains(&z) {
                [245.0, 245.0, 245.0]
            } else {
                [165.0, 200.0, 188.0]
            }
        }
        Place::Kitchen => {
            if (0.9..1.5).contains(&z) {
                tiles(
                    u,
                    z,
                    0.15,
                    0.008,
                    [240.0, 240.0, 232.0],
                    [150.0, 150.0, 140.0],
                )
            } else {
                [232.0, 218.0, 120.0]
            }
        }
        Place::Bathroom => {
            if (1.2..1.9).contains(&z) && u.rem_euclid(3.5) < 1.5 {
                [190.0, 200.0, 210.0] // mirror
            } else if (1.0..1.08).contains(&z) {
                [40.0, 80.0, 160.0]
            } else {
                tiles(
                    u,
                    z,
                    0.2,
                    0.01,
                    [205.0, 225.0, 240.0],
                    [140.0, 150.0, 160.0],
                )
            }
        }
        Place::PrinterArea => {
            // Posters.
            let m = u.rem_euclid(2.0);
            if (0.4..1.1).contains(&m) && (1.1..1.9).contains(&z) {
                if z > 1.6 {
                    [200.0, 40.0, 40.0]
                } else {
                    [40.0, 90.0, 170.0]
                }
            } else {
                [232.0, 165.0, 105.0]
            }
        }
    };
    (c, false)
}

fn object_colour(kind: Object, u: f64, z: f64, g: f64, seed: u64) -> (Colour, bool) {
    let plain = |c: Colour| (c.map(|v| v + g), false);
    let wood = [150.0, 105.0, 65.0];
    match kind {
        Object::Desk | Object::Table => {
            if z > 0.7 {
                plain(scale(wood, 1.15))
            } else {
                plain(wood)
            }
        }
        Object::Monitor => {
            let m = u.rem_euclid(0.6);
            let screen = (0.04..0.56).contains(&m) && (0.82..1.11).contains(&z);
            if screen {
                let line = ((z * 40.0).floor() as i64).rem_euclid(3) == 0;
                (
                    if line {
                        [60.0, 110.0, 190.0]
                    } else {
                        [90.0, 150.0, 225.0]
                    },
                    true,
                )
            } else {
                plain([30.0, 30.0, 32.0])
            }
        }
        Object::Chair => plain([40.0, 45.0, 60.0]),
        Object::Bookshelf => {
            // Shelves every 0.4 m, books of random colours and widths on them.
            let shelf = z.rem_euclid(0.4) < 0.04 || z > 1.96;
            if shelf {
                plain(wood)
            } else {
                let book = grain(seed, u, (z / 0.4).floor(), 0.05);
                let palette = [
                    [150.0, 30.0, 30.0],
                    [30.0, 70.0, 140.0],
                    [40.0, 120.0, 60.0],
                    [210.0, 190.0, 120.0],
                    [90.0, 60.0, 40.0],
                ];
                plain(palette[(book * 5.0) as usize % 5])
            }
        }
        Object::Cabinet => {
            if z.rem_euclid(0.36) < 0.02 {
                plain([90.0, 90.0, 95.0])
            } else {
                plain([150.0, 155.0, 160.0])
            }
        }
        Object::Counter => {
            if z > 0.86 {
                plain([70.0, 70.0, 75.0]) // worktop
            } else if u.rem_euclid(0.6) < 0.02 {
                plain([120.0, 120.0, 120.0])
            } else if (0.7..0.74).contains(&z) && u.rem_euclid(0.6) < 0.2 {
                plain([60.0, 60.0, 60.0]) // handles
            } else {
                plain([235.0, 235.0, 230.0])
            }
        }
        Object::WallCabinet => {
            if u.rem_euclid(0.6) < 0.02 {
                plain([120.0, 120.0, 120.0])
            } else {
                plain([225.0, 225.0, 218.0])
            }
        }
        Object::Fridge => {
            if (1.18..1.22).contains(&z) {
                plain([120.0, 120.0, 125.0])
            } else if (0.9..1.1).contains(&z) && u.rem_euclid(0.75) < 0.06 {
                plain([90.0, 90.0, 95.0])
            } else {
                plain([245.0, 245.0, 248.0])
            }
        }
        Object::Microwave => {
            if u.rem_euclid(0.55) < 0.35 && (0.95..1.15).contains(&z) {
                plain([25.0, 25.0, 25.0])
            } else {
                plain([200.0, 200.0, 205.0])
            }
        }
        Object::Sink => {
            if z > 0.78 {
                plain([250.0, 250.0, 250.0])
            } else {
                plain([170.0, 175.0, 180.0])
            }
        }
        Object::Partition => plain([150.0, 160.0, 175.0]),
        Object::Toilet => plain([248.0, 248.0, 248.0]),
        Object::Printer => {
            if z > 1.0 {
                plain([60.0, 62.0, 70.0]) // control panel and scanner lid
            } else if z.rem_euclid(0.25) < 0.03 {
                plain([110.0, 110.0, 115.0]) // paper trays
            } else {
                plain([215.0, 215.0, 210.0])
            }
        }
        Object::PaperShelf => {
            if z.rem_euclid(0.4) < 0.05 {
                plain([120.0, 120.0, 120.0])
            } else {
                plain([250.0, 250.0, 245.0]) // reams of paper
            }
        }
        Object::Bin => plain([30.0, 90.0, 170.0]),
        Object::Plant => {
            if z < 0.4 {
                plain([150.0, 80.0, 50.0]) // pot
            } else {
                plain(scale(
                    [40.0, 130.0, 50.0],
                    0.7 + 0.6 * grain(seed, u, z, 0.07),
                ))
            }
        }
        Object::Extinguisher => plain([200.0, 20.0, 20.0]),
        Object::Bench => plain(wood),
        Object::VendingMachine => {
            if (0.8..1.6).contains(&z) && u.rem_euclid(0.8) < 0.55 {
                let item = grain(seed, u, z, 0.1);
                ([200.0 * item + 40.0, 120.0, 255.0 - 200.0 * item], true)
            } else {
                plain([180.0, 30.0, 40.0])
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn face(a: [f64; 2], b: [f64; 2]) -> Face {
        Face {
            a,
            b,
            z0: 0.0,
            z1: WALL_HEIGHT,
            surface: Surface::Jamb,
            opaque: true,
        }
    }

    #[test]
    fn a_ray_meets_a_face_where_the_lines_cross() {
        // From (0, 0) along +x, the face x = 2 from y = −1 to 3 is hit at t = 2, a quarter of the way up.
        let (t, u) = intersect([0.0, 0.0], [1.0, 0.0], &face([2.0, -1.0], [2.0, 3.0])).unwrap();
        approx::assert_relative_eq!(t, 2.0, epsilon = 1e-12);
        approx::assert_relative_eq!(u, 0.25, epsilon = 1e-12);
        // Behind the camera, beside the face, or parallel to it: no hit.
        assert!(intersect([0.0, 0.0], [-1.0, 0.0], &face([2.0, -1.0], [2.0, 3.0])).is_none());
        assert!(intersect([0.0, 0.0], [1.0, 0.0], &face([2.0, 1.0], [2.0, 3.0])).is_none());
        assert!(intersect([0.0, 0.0], [1.0, 0.0], &face([1.0, 1.0], [3.0, 1.0])).is_none());
    }

    #[test]
    fn floor_below_the_horizon_ceiling_above() {
        // Looking down the corridor (+x from its west end): the bottom row is the floor at
        // p = f·1.0 / 119.5 = 2.1 m, the top row the ceiling at p = f·1.6 / 119.5 = 3.4 m; both lie in the
        // corridor, whose linoleum is darker than its ceiling tiles.
        let world = World::new(0);
        let pose = Pose {
            t: 0.0,
            x: 1.0,
            y: 5.1,
            heading: 0.0,
        };
        let img = render(&world, &pose, Lighting::Cloudy, 0);
        assert_eq!(img.dimensions(), (WIDTH, HEIGHT));
        let sum = |p: &Rgb<u8>| p.0.iter().map(|&v| v as u32).sum::<u32>();
        assert!(sum(img.get_pixel(160, 237)) + 60 < sum(img.get_pixel(160, 2)));
    }

    #[test]
    fn night_is_darker_than_day() {
        let world = World::new(0);
        let pose = Pose {
            t: 0.0,
            x: 10.0,
            y: 2.0,
            heading: -1.0,
        };
        let mean = |l| {
            let img = render(&world, &pose, l, 0);
            img.pixels()
                .map(|p| p.0.iter().map(|&v| v as f64).sum::<f64>())
                .sum::<f64>()
        };
        assert!(mean(Lighting::Night) < 0.8 * mean(Lighting::Cloudy));
    }
}
