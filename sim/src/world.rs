//! The demo's building: a floor plan of rooms of six place categories along a corridor, the furniture of each
//! category, and the robot's runs through it.
//!
//! ```text
//!  y=10.4 +-----------+--------+---------+
//!         |  2PO-A    | PA-A   | 1PO-B   |           north rooms, doors on y = 6.2
//!  y=6.2  +----D------+==open==+---D-----+---------+
//!         |  CR-A   corridor                       |  x = 0 … 16
//!  y=4    +-----D-+----D---+-------D-----+---------+
//!         | 1PO-A | TL-A   |  KT-A       |           south rooms, doors on y = 4
//!  y=0    +-------+--------+-------------+
//!         x=0     4        7.5           13
//! ```
//!
//! Everything is axis-aligned: each room's walls are inset by half a wall thickness, so the two faces of a
//! wall belong to the two rooms it separates (and carry their textures), and door gaps get jambs. Every random
//! choice (furniture jitter, colour shifts, route jitter, heading sway) comes from the world's seed.

use std::f64::consts::PI;

use anyhow::Result;

use topomap_io::bad_input;

/// Height of every wall, in metres.
pub const WALL_HEIGHT: f64 = 2.6;
/// Half a wall's thickness: room walls are inset by this much from the wall lines of the plan.
const HALF_WALL: f64 = 0.05;
/// The y of the corridor's centre line, where the robot walks between rooms.
const CORRIDOR_Y: f64 = 5.1;
/// How far a turn on the spot counts as travel when frames are spread along a run: 0.25 m per radian, so a
/// right-angle turn takes about four frames at 0.1 m spacing, as a robot turning at ~0.6 rad/s would.
const TURN_METRES_PER_RAD: f64 = 0.25;
/// Seconds between frames (COLD's camera ran at about 5 Hz; at 0.1 m per frame that is 0.5 m/s).
const FRAME_SECONDS: f64 = 0.2;
/// The fewest frames a run may have: below that a room is crossed in one or two frames.
pub const MIN_FRAMES_PER_RUN: usize = 30;

/// The place categories of the demo building, with COLD's room codes (see [`topomap_io::dataset::COLD_PLACES`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Place {
    /// `CR`.
    Corridor,
    /// `1PO`.
    OnePersonOffice,
    /// `2PO`.
    TwoPersonOffice,
    /// `KT`.
    Kitchen,
    /// `TL`.
    Bathroom,
    /// `PA`.
    PrinterArea,
}

impl Place {
    /// Every category, in the order the report lists them.
    pub const ALL: [Place; 6] = [
        Place::Corridor,
        Place::OnePersonOffice,
        Place::TwoPersonOffice,
        Place::Kitchen,
        Place::Bathroom,
        Place::PrinterArea,
    ];

    /// COLD's room code.
    pub fn code(self) -> &'static str {
        match self {
            Place::Corridor => "CR",
            Place::OnePersonOffice => "1PO",
            Place::TwoPersonOffice => "2PO",
            Place::Kitchen => "KT",
            Place::Bathroom => "TL",
            Place::PrinterArea => "PA",
        }
    }

    /// The category name the dataset reader gives this room code (`corridor`, `kitchen`, …).
    pub fn name(self) -> &'static str {
        topomap_io::dataset::COLD_PLACES
            .iter()
            .find(|(code, _)| *code == self.code())
            .map(|(_, name)| *name)
            .expect("every demo room code is a COLD room code")
    }

    /// Index into [`Place::ALL`].
    pub fn index(self) -> usize {
        Place::ALL.iter().position(|&p| p == self).expect("listed")
    }
}

/// An axis-aligned room.
#[derive(Debug, Clone, PartialEq)]
pub struct Room {
    /// COLD-style room id: code and part (`KT-A`).
    pub id: String,
    /// Its category.
    pub place: Place,
    /// Lower-left corner (x, y) in metres.
    pub min: [f64; 2],
    /// Upper-right corner.
    pub max: [f64; 2],
}

impl Room {
    fn contains(&self, p: [f64; 2]) -> bool {
        (self.min[0]..=self.max[0]).contains(&p[0]) && (self.min[1]..=self.max[1]).contains(&p[1])
    }
}

/// The furniture and fittings the renderer draws, each with its own look.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Object {
    /// A desk.
    Desk,
    /// A monitor.
    Monitor,
    /// A chair.
    Chair,
    /// A bookshelf.
    Bookshelf,
    /// A cabinet.
    Cabinet,
    /// A counter.
    Counter,
    /// A wall cabinet.
    WallCabinet,
    /// A fridge.
    Fridge,
    /// A microwave.
    Microwave,
    /// A table.
    Table,
    /// A sink.
    Sink,
    /// A partition.
    Partition,
    /// A toilet.
    Toilet,
    /// A printer.
    Printer,
    /// A paper shelf.
    PaperShelf,
    /// A bin.
    Bin,
    /// A plant.
    Plant,
    /// A extinguisher.
    Extinguisher,
    /// A bench.
    Bench,
    /// A vending machine.
    VendingMachine,
}

/// What a vertical face is made of.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Surface {
    /// A room's wall face.
    Wall {
        /// The category of the room it faces.
        place: Place,
        /// Exterior walls have windows.
        exterior: bool,
    },
    /// The frame of a door gap.
    Jamb,
    /// A face of a piece of furniture.
    Object(Object),
}

/// A vertical rectangle standing on the segment a–b, from height z0 to z1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Face {
    /// One end of the segment (x, y), metres.
    pub a: [f64; 2],
    /// The other end.
    pub b: [f64; 2],
    /// The bottom height.
    pub z0: f64,
    /// The top height.
    pub z1: f64,
    /// What it is made of.
    pub surface: Surface,
    /// Walls stop a ray; furniture is drawn in front of them.
    pub opaque: bool,
}

/// Lighting of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lighting {
    /// Daylight through the windows.
    Cloudy,
    /// Ceiling lights only, dark windows.
    Night,
}

impl Lighting {
    /// COLD's condition name.
    pub fn name(self) -> &'static str {
        match self {
            Lighting::Cloudy => "cloudy",
            Lighting::Night => "night",
        }
    }
}

/// One robot pose: capture time, position and heading (radians, counter-clockwise from +x).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Capture time, seconds.
    pub t: f64,
    /// x, metres.
    pub x: f64,
    /// y, metres.
    pub y: f64,
    /// Heading, radians.
    pub heading: f64,
}

impl Pose {
    /// The COLD `std_cam` file name, which carries the pose.
    pub fn file_name(&self) -> String {
        format!(
            "t{:.6}_x{:.6}_y{:.6}_a{:.6}.jpeg",
            self.t, self.x, self.y, self.heading
        )
    }
}

/// One run through the building: a COLD sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    /// COLD sequence name `<lab>_seq<N>_<condition><k>`.
    pub name: String,
    /// Its lighting.
    pub lighting: Lighting,
    /// The robot's poses, one per frame, in time order.
    pub poses: Vec<Pose>,
    /// The room id of every pose.
    pub rooms: Vec<String>,
}

/// The building.
#[derive(Debug, Clone)]
pub struct World {
    /// The seed every random choice of the world and its runs comes from.
    pub seed: u64,
    /// Rooms; the corridor first.
    pub rooms: Vec<Room>,
    /// Every vertical face.
    pub faces: Vec<Face>,
    /// Colour multipliers per category, shifted a little by the seed.
    pub tints: [[f64; 3]; 6],
    doors: Vec<Door>,
}

/// A gap in the wall line `y = at` from x0 to x1, between `room` and the corridor.
#[derive(Debug, Clone, Copy)]
struct Door {
    room: usize,
    at: f64,
    x0: f64,
    x1: f64,
}

/// splitmix64's finalizer: the hash every seeded choice is drawn from.
pub fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A uniform number in [-1, 1) from a seed and a stream of keys.
pub fn unit(seed: u64, keys: &[u64]) -> f64 {
    let h = keys.iter().fold(mix(seed), |h, &k| mix(h ^ k));
    (h >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

impl World {
    /// The building for `seed`.
    pub fn new(seed: u64) -> World {
        let room = |id: &str, place, min, max| Room {
            id: id.to_string(),
            place,
            min,
            max,
        };
        let rooms = vec![
            room("CR-A", Place::Corridor, [0.0, 4.0], [16.0, 6.2]),
            room("1PO-A", Place::OnePersonOffice, [0.0, 0.0], [4.0, 4.0]),
            room("TL-A", Place::Bathroom, [4.0, 0.0], [7.5, 4.0]),
            room("KT-A", Place::Kitchen, [7.5, 0.0], [13.0, 4.0]),
            room("2PO-A", Place::TwoPersonOffice, [0.0, 6.2], [6.0, 10.4]),
            room("PA-A", Place::PrinterArea, [6.0, 6.2], [9.0, 10.4]),
            room("1PO-B", Place::OnePersonOffice, [9.0, 6.2], [13.0, 10.4]),
        ];
        let doors = vec![
            Door {
                room: 1,
                at: 4.0,
                x0: 2.6,
                x1: 3.5,
            },
            Door {
                room: 2,
                at: 4.0,
                x0: 5.3,
                x1: 6.2,
            },
            Door {
                room: 3,
                at: 4.0,
                x0: 8.2,
                x1: 9.4,
            },
            Door {
                room: 4,
                at: 6.2,
                x0: 4.6,
                x1: 5.5,
            },
            // The printer area is an alcove: open to the corridor over most of its width.
            Door {
                room: 5,
                at: 6.2,
                x0: 6.3,
                x1: 8.7,
            },
            Door {
                room: 6,
                at: 6.2,
                x0: 9.6,
                x1: 10.5,
            },
        ];
        let tints = std::array::from_fn(|i| {
            std::array::from_fn(|c| 1.0 + 0.06 * unit(seed, &[1, i as u64, c as u64]))
        });
        let mut world = World {
            seed,
            rooms,
            faces: Vec::new(),
            tints,
            doors,
        };
        world.build_walls();
        world.furnish();
        world
    }

    /// The room `p` lies in (the first listed, where rooms touch), if any.
    pub fn room_at(&self, p: [f64; 2]) -> Option<&Room> {
        self.rooms.iter().find(|r| r.contains(p))
    }

    fn build_walls(&mut self) {
        let lo = [0.0, 0.0];
        let hi = [16.0, 10.4];
        let mut faces = Vec::new();
        for (i, room) in self.rooms.iter().enumerate() {
            let [x0, y0] = room.min.map(|v| v + HALF_WALL);
            let [x1, y1] = room.max.map(|v| v - HALF_WALL);
            let exterior_y = |y: f64| y == lo[1] || y == hi[1];
            let exterior_x = |x: f64| x == lo[0] || x == hi[0];
            // Horizontal walls: split at the doors on their wall line.
            for (y_line, y) in [(room.min[1], y0), (room.max[1], y1)] {
                let gaps: Vec<(f64, f64)> = self
                    .doors
                    .iter()
                    .filter(|d| d.at == y_line && (d.room == i || i == 0))
                    .map(|d| (d.x0, d.x1))
                    .collect();
                let surface = Surface::Wall {
                    place: room.place,
                    exterior: exterior_y(y_line),
                };
                for (a, b) in split(x0, x1, &gaps) {
                    faces.push(wall([a, y], [b, y], surface));
                }
                for (g0, g1) in gaps.into_iter().filter(|g| g.0 > x0 && g.1 < x1) {
                    let (ya, yb) = (y_line - HALF_WALL, y_line + HALF_WALL);
                    faces.push(wall([g0, ya], [g0, yb], Surface::Jamb));
                    faces.push(wall([g1, ya], [g1, yb], Surface::Jamb));
                }
            }
            for (x_line, x) in [(room.min[0], x0), (room.max[0], x1)] {
                let surface = Surface::Wall {
                    place: room.place,
                    exterior: exterior_x(x_line) && i == 0,
                };
                faces.push(wall([x, y0], [x, y1], surface));
            }
        }
        self.faces = faces;
    }

    /// Furniture of every room, laid out in room coordinates (s across the room, d in from the door wall) so
    /// that one layout per category serves rooms on both sides of the corridor.
    fn furnish(&mut self) {
        use Object::*;
        let mut boxes: Vec<([f64; 4], f64, f64, Object)> = Vec::new();
        for (i, room) in self.rooms.iter().enumerate().skip(1) {
            let w = room.max[0] - room.min[0];
            let depth = room.max[1] - room.min[1];
            let door_on_top = room.max[1] <= 4.0 + 1e-9;
            let jitter = |k: u64| 0.15 * unit(self.seed, &[2, i as u64, k]);
            let layout: Vec<([f64; 4], f64, f64, Object)> = match room.place {
                Place::OnePersonOffice => vec![
                    ([0.6, depth - 0.75, 2.2, depth - 0.05], 0.0, 0.75, Desk),
                    ([1.1, depth - 0.45, 1.7, depth - 0.39], 0.77, 1.15, Monitor),
                    ([1.2, depth - 1.25, 1.7, depth - 0.85], 0.0, 0.95, Chair),
                    ([0.05, 0.9, 0.4, 2.3], 0.0, 2.0, Bookshelf),
                    ([w - 0.5, 1.0, w - 0.05, 1.8], 0.0, 1.1, Cabinet),
                ],
                Place::TwoPersonOffice => vec![
                    ([0.5, depth - 0.75, 2.0, depth - 0.05], 0.0, 0.75, Desk),
                    ([0.9, depth - 0.45, 1.5, depth - 0.39], 0.77, 1.15, Monitor),
                    ([0.9, depth - 1.25, 1.4, depth - 0.85], 0.0, 0.95, Chair),
                    ([3.6, depth - 0.75, 5.1, depth - 0.05], 0.0, 0.75, Desk),
                    ([4.0, depth - 0.45, 4.6, depth - 0.39], 0.77, 1.15, Monitor),
                    ([4.1, depth - 1.25, 4.6, depth - 0.85], 0.0, 0.95, Chair),
                    ([w - 0.4, 0.8, w - 0.05, 2.2], 0.0, 2.0, Bookshelf),
                    ([0.1, 0.5, 0.5, 0.9], 0.0, 1.2, Plant),
                ],
                Place::Kitchen => vec![
                    ([0.05, depth - 0.65, 3.5, depth - 0.05], 0.0, 0.9, Counter),
                    (
                        [0.05, depth - 0.4, 3.5, depth - 0.05],
                        1.5,
                        2.2,
                        WallCabinet,
                    ),
                    ([0.4, depth - 0.5, 0.95, depth - 0.1], 0.9, 1.2, Microwave),
                    ([3.7, depth - 0.75, 4.45, depth - 0.05], 0.0, 1.9, Fridge),
                    ([w - 1.1, 0.3, w - 0.1, 1.1], 0.0, 0.75, Table),
                    ([0.1, 0.4, 0.5, 0.8], 0.0, 0.7, Bin),
                ],
                Place::Bathroom => vec![
                    ([0.05, 0.6, 0.6, 2.2], 0.0, 0.85, Sink),
                    ([1.2, depth - 1.3, 1.25, depth - 0.05], 0.15, 2.0, Partition),
                    ([2.3, depth - 1.3, 2.35, depth - 0.05], 0.15, 2.0, Partition),
                    ([1.5, depth - 0.65, 1.95, depth - 0.05], 0.0, 0.45, Toilet),
                    ([2.6, depth - 0.65, 3.05, depth - 0.05], 0.0, 0.45, Toilet),
                ],
                Place::PrinterArea => vec![
                    ([0.8, depth - 0.8, 1.9, depth - 0.1], 0.0, 1.15, Printer),
                    ([w - 0.45, 1.0, w - 0.05, 2.6], 0.0, 1.6, PaperShelf),
                    ([0.1, 1.2, 0.5, 1.6], 0.0, 0.7, Bin),
                ],
                Place::Corridor => Vec::new(),
            };
            for (k, ([s0, d0, s1, d1], z0, z1, kind)) in layout.into_iter().enumerate() {
                // Furniture against a wall keeps to it: only slide along the wall.
                let js = jitter(k as u64);
                let (s0, s1) = (
                    (s0 + js).clamp(0.05, w - 0.05),
                    (s1 + js).clamp(0.05, w - 0.05),
                );
                let (ya, yb) = if door_on_top {
                    (room.max[1] - d1, room.max[1] - d0)
                } else {
                    (room.min[1] + d0, room.min[1] + d1)
                };
                boxes.push(([room.min[0] + s0, ya, room.min[0] + s1, yb], z0, z1, kind));
            }
        }
        let dx = 0.3 * unit(self.seed, &[3]);
        boxes.extend([
            ([12.2 + dx, 5.7, 12.6 + dx, 6.1], 0.0, 1.2, Plant),
            ([1.0, 4.1, 1.4, 4.5], 0.0, 1.2, Plant),
            ([6.6 + dx, 4.06, 6.8 + dx, 4.22], 0.3, 0.9, Extinguisher),
            ([13.6, 5.75, 15.1, 6.14], 0.0, 0.45, Bench),
            ([15.1, 4.1, 15.9, 4.9], 0.0, 1.8, VendingMachine),
        ]);
        for ([x0, y0, x1, y1], z0, z1, kind) in boxes {
            let s = Surface::Object(kind);
            let face = |a, b| Face {
                a,
                b,
                z0,
                z1,
                surface: s,
                opaque: false,
            };
            self.faces.extend([
                face([x0, y0], [x1, y0]),
                face([x1, y0], [x1, y1]),
                face([x1, y1], [x0, y1]),
                face([x0, y1], [x0, y0]),
            ]);
        }
    }

    /// A route's waypoints through room `i`: from the corridor through the door, around a loop inside, and
    /// back out. `reverse` walks the loop the other way round.
    fn room_visit(&self, i: usize, reverse: bool) -> Vec<[f64; 2]> {
        let room = &self.rooms[i];
        let door = self
            .doors
            .iter()
            .find(|d| d.room == i)
            .expect("every room has a door");
        let x = 0.5 * (door.x0 + door.x1);
        let inward = if door.at <= room.min[1] + 1e-9 {
            1.0
        } else {
            -1.0
        };
        let inside = [x, door.at + inward * 0.8];
        let (s0, s1) = (room.min[0] + 1.2, room.max[0] - 1.2);
        let (d0, d1) = (door.at + inward * 1.3, door.at + inward * 2.5);
        let mut lp = [[s0, d0], [s0, d1], [s1, d1], [s1, d0]];
        // Enter the loop at its corner nearest the door.
        let first = (0..4)
            .min_by(|&a, &b| dist(lp[a], inside).total_cmp(&dist(lp[b], inside)))
            .expect("four corners");
        lp.rotate_left(first);
        if reverse {
            lp[1..].reverse();
        }
        let mut points = vec![[x, CORRIDOR_Y], inside];
        points.extend(lp.iter().copied());
        points.push(lp[0]);
        points.extend([inside, [x, CORRIDOR_Y]]);
        points
    }

    /// A route visiting `rooms` in order (each a room index) from the corridor's west end to its east end.
    fn route(&self, rooms: &[usize], reverse_loops: bool, end_x: f64) -> Vec<[f64; 2]> {
        let mut points = vec![[0.8, CORRIDOR_Y]];
        for &i in rooms {
            points.extend(self.room_visit(i, reverse_loops));
        }
        points.push([end_x, CORRIDOR_Y]);
        points
    }

    /// The demo's three runs, `frames` frames in all (at least [`MIN_FRAMES_PER_RUN`] per run):
    /// - `demo_seq2_cloudy1`: every room, west to east (mapped; the place MLP learns from it);
    /// - `demo_seq2_night1`: the same path backwards at night (mapped);
    /// - `demo_seq1_cloudy2`: a shorter tour in another order with its loops reversed and a stop in the kitchen
    ///   (held out: localized on the map).
    ///
    /// Frames are spread evenly along each run's path, turns on the spot counted as travel.
    pub fn runs(&self, frames: usize) -> Result<Vec<Run>> {
        let tour = self.route(&[1, 4, 2, 5, 3, 6], false, 15.0);
        let mut back = tour.clone();
        back.reverse();
        // The held-out tour: kitchen, printer area, office B, then west again to the bathroom and office 2PO.
        let mut other = self.route(&[3, 5, 6], true, 11.0);
        other.extend(self.room_visit(2, true));
        other.extend(self.room_visit(4, true));
        other.push([1.5, CORRIDOR_Y]);
        let specs = [
            ("demo_seq2_cloudy1", Lighting::Cloudy, tour, None),
            ("demo_seq2_night1", Lighting::Night, back, None),
            ("demo_seq1_cloudy2", Lighting::Cloudy, other, Some(3usize)),
        ];
        let paths: Vec<Path> = specs
            .iter()
            .enumerate()
            .map(|(r, (_, _, points, _))| Path::new(&self.jittered(points, r as u64)))
            .collect();
        let total: f64 = paths.iter().map(|p| p.length).sum();
        let min_total = MIN_FRAMES_PER_RUN * specs.len();
        if frames < min_total {
            return Err(bad_input!(
                "--frames {frames}: the demo needs at least {min_total} frames ({MIN_FRAMES_PER_RUN} per run)"
            ));
        }
        let mut left = frames;
        let mut runs = Vec::new();
        for (r, ((name, lighting, _, stop), path)) in specs.into_iter().zip(&paths).enumerate() {
            let after = paths.len() - 1 - r;
            let n = if after == 0 {
                left
            } else {
                ((frames as f64 * path.length / total).round() as usize)
                    .clamp(MIN_FRAMES_PER_RUN, left - MIN_FRAMES_PER_RUN * after)
            };
            left -= n;
            // A stop: the robot stands still for 4 % of the run at a waypoint of the path.
            let still = stop.map(|w| (path.at_waypoint[w], (n / 25).max(2)));
            let poses = path.sample(n, still, self.seed, r as u64);
            let rooms = poses
                .iter()
                .map(|p| {
                    self.room_at([p.x, p.y])
                        .map_or_else(|| self.rooms[0].id.clone(), |room| room.id.clone())
                })
                .collect();
            runs.push(Run {
                name: name.to_string(),
                lighting,
                poses,
                rooms,
            });
        }
        Ok(runs)
    }

    /// The route's waypoints moved by up to 8 cm, differently in each run, so no two runs retrace each other.
    fn jittered(&self, points: &[[f64; 2]], run: u64) -> Vec<[f64; 2]> {
        points
            .iter()
            .enumerate()
            .map(|(k, p)| {
                let j = |c: u64| 0.08 * unit(self.seed, &[4, run, k as u64, c]);
                [p[0] + j(0), p[1] + j(1)]
            })
            .collect()
    }
}

/// `[a, b]` minus the gaps.
fn split(a: f64, b: f64, gaps: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let mut start = a;
    let mut sorted = gaps.to_vec();
    sorted.sort_by(|x, y| x.0.total_cmp(&y.0));
    for (g0, g1) in sorted {
        if g0 > start {
            out.push((start, g0.min(b)));
        }
        start = start.max(g1);
    }
    if start < b {
        out.push((start, b));
    }
    out
}

fn wall(a: [f64; 2], b: [f64; 2], surface: Surface) -> Face {
    Face {
        a,
        b,
        z0: 0.0,
        z1: WALL_HEIGHT,
        surface,
        opaque: true,
    }
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// The angle from `from` to `to`, in (−π, π].
fn turn(from: f64, to: f64) -> f64 {
    let mut d = (to - from) % (2.0 * PI);
    if d > PI {
        d -= 2.0 * PI;
    } else if d <= -PI {
        d += 2.0 * PI;
    }
    d
}

/// A straight leg (start ≠ end, one heading) or a turn on the spot (start = end): start, end, heading at the
/// start and at the end, and the length it counts for.
type Move = ([f64; 2], [f64; 2], f64, f64, f64);

/// A route as moves: straight legs and turns on the spot between them.
struct Path {
    moves: Vec<Move>,
    /// Cumulative length at the start of each move.
    starts: Vec<f64>,
    length: f64,
    /// Cumulative length at each waypoint.
    at_waypoint: Vec<f64>,
}

impl Path {
    fn new(points: &[[f64; 2]]) -> Path {
        let mut moves = Vec::new();
        let mut at_waypoint = vec![0.0];
        let mut heading: Option<f64> = None;
        let mut length = 0.0;
        for w in points.windows(2) {
            let (a, b) = (w[0], w[1]);
            let d = dist(a, b);
            if d < 1e-9 {
                at_waypoint.push(length);
                continue;
            }
            let h = (b[1] - a[1]).atan2(b[0] - a[0]);
            if let Some(h0) = heading {
                let dh = turn(h0, h);
                let l = dh.abs() * TURN_METRES_PER_RAD;
                moves.push((a, a, h0, h0 + dh, l));
                length += l;
            }
            moves.push((a, b, h, h, d));
            length += d;
            at_waypoint.push(length);
            heading = Some(h);
        }
        let mut starts = Vec::with_capacity(moves.len());
        let mut s = 0.0;
        for m in &moves {
            starts.push(s);
            s += m.4;
        }
        Path {
            moves,
            starts,
            length,
            at_waypoint,
        }
    }

    /// The pose at length `s` along the path (heading not yet swayed).
    fn at(&self, s: f64) -> ([f64; 2], f64) {
        let k = self.starts.partition_point(|&st| st <= s).saturating_sub(1);
        let (a, b, h0, h1, l) = self.moves[k];
        let f = if l > 0.0 {
            ((s - self.starts[k]) / l).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (
            [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])],
            h0 + f * (h1 - h0),
        )
    }

    /// `n` poses spread evenly along the path, `still` = (length, count) frames standing at one point among
    /// them; headings sway by a few degrees as a real robot's do, differently in each run.
    fn sample(&self, n: usize, still: Option<(f64, usize)>, seed: u64, run: u64) -> Vec<Pose> {
        let (stop_at, stop_n) = still.unwrap_or((f64::INFINITY, 0));
        let moving = n - stop_n.min(n);
        let phase = PI * unit(seed, &[5, run]);
        let t0 = 1_700_000_000.0 + 86_400.0 * run as f64;
        let mut poses = Vec::with_capacity(n);
        let mut stopped = false;
        for k in 0..moving {
            let s = if moving > 1 {
                self.length * k as f64 / (moving - 1) as f64
            } else {
                0.0
            };
            let mut push = |s: f64| {
                let (p, h) = self.at(s);
                let sway = 0.04 * (0.9 * s + phase).sin();
                let heading = turn(0.0, h + sway);
                poses.push(Pose {
                    t: t0 + FRAME_SECONDS * poses.len() as f64,
                    x: p[0],
                    y: p[1],
                    heading,
                });
            };
            if !stopped && s >= stop_at {
                stopped = true;
                for _ in 0..stop_n {
                    push(stop_at);
                }
            }
            push(s);
        }
        poses
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_removes_the_gaps() {
        assert_eq!(
            split(0.0, 10.0, &[(2.0, 3.0), (5.0, 6.0)]),
            vec![(0.0, 2.0), (3.0, 5.0), (6.0, 10.0)]
        );
        assert_eq!(split(0.0, 10.0, &[]), vec![(0.0, 10.0)]);
        assert_eq!(
            split(0.0, 10.0, &[(0.0, 1.0), (9.0, 10.0)]),
            vec![(1.0, 9.0)]
        );
    }

    #[test]
    fn turns_take_the_short_way_round() {
        // From 170° to −170° is a 20° turn to the left, not 340° to the right.
        let d = turn(170f64.to_radians(), (-170f64).to_radians());
        approx::assert_relative_eq!(d, 20f64.to_radians(), epsilon = 1e-12);
        approx::assert_relative_eq!(turn(0.0, -PI / 2.0), -PI / 2.0, epsilon = 1e-12);
    }

    #[test]
    fn a_path_counts_turns_as_travel() {
        // 2 m east, a left turn of π/2 (0.25 m/rad · π/2 = 0.3927 m), 1 m north: 3.3927 m.
        let p = Path::new(&[[0.0, 0.0], [2.0, 0.0], [2.0, 1.0]]);
        approx::assert_relative_eq!(p.length, 3.0 + 0.25 * PI / 2.0, epsilon = 1e-12);
        let (pos, h) = p.at(1.0);
        assert_eq!((pos, h), ([1.0, 0.0], 0.0));
        // Half-way through the turn: still at (2, 0), heading π/4.
        let (pos, h) = p.at(2.0 + 0.125 * PI / 2.0);
        approx::assert_relative_eq!(pos[0], 2.0, epsilon = 1e-12);
        approx::assert_relative_eq!(h, PI / 4.0, epsilon = 1e-12);
    }

    #[test]
    fn runs_have_the_frames_asked_for_and_stay_in_rooms() {
        let world = World::new(7);
        let runs = world.runs(600).unwrap();
        assert_eq!(runs.iter().map(|r| r.poses.len()).sum::<usize>(), 600);
        for run in &runs {
            for (p, room) in run.poses.iter().zip(&run.rooms) {
                assert!(
                    world.room_at([p.x, p.y]).is_some(),
                    "{} {p:?} outside",
                    run.name
                );
                assert!(!room.is_empty());
            }
        }
        let places: std::collections::BTreeSet<&str> = runs[0]
            .rooms
            .iter()
            .map(|r| r.split('-').next().unwrap())
            .collect();
        assert_eq!(
            places.len(),
            6,
            "the first run visits every category: {places:?}"
        );
        // The held-out run stands still for 4 % of its frames: identical poses one after the other (turns on
        // the spot keep the position but not the heading).
        let same = |a: &Pose, b: &Pose| (a.x, a.y, a.heading) == (b.x, b.y, b.heading);
        let still = runs[2]
            .poses
            .windows(2)
            .filter(|w| same(&w[0], &w[1]))
            .count();
        assert_eq!(still, runs[2].poses.len() / 25 - 1);
        assert_eq!(
            runs[0]
                .poses
                .windows(2)
                .filter(|w| same(&w[0], &w[1]))
                .count(),
            0
        );
        assert!(World::new(0).runs(60).is_err());
    }
}
