//! Procedural rooms, deterministic from a seed (DESIGN.md §5): rectangular and L-shaped
//! bedrooms, living rooms and offices built from axis-aligned boxes, with doors, windows,
//! curtains and furniture of the 15 classes placed by simple rules, every surface with a
//! procedural material, every object with an instance id.
//!
//! Room frame: y up, floor at y = 0, x and z horizontal, metres.
//!
//! The types and `generate` are here; `plan` lays out the floor, walls and openings,
//! `furnish` places the furniture of each kind of room, `classes` names the semantic classes.

mod classes;
mod furnish;
mod plan;

pub use classes::{CLASSES, class};

use crate::rng::Rng;

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
/// What a room is furnished as.
pub enum RoomKind {
    /// A bedroom.
    Bedroom,
    /// A living room.
    LivingRoom,
    /// An office.
    Office,
}

/// How a room's contents relate across its walls.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum Layout {
    /// Every piece against a wall drawn at random, every wall of one material: without
    /// overlap, nothing seen tells which wall is behind the camera.
    #[default]
    Independent,
    /// Rooms laid out as people do: one wall (the anchor, often of an accent material) holds
    /// the sofa, the bed's head or the desks; the wall opposite holds the television facing it
    /// (or the office's cabinets); windows go on the two side walls. What one wall holds tells
    /// what the one opposite holds.
    Tied,
}

impl Layout {
    /// Whether this is the default (manifests of such rooms leave the field out).
    pub fn is_independent(&self) -> bool {
        *self == Layout::Independent
    }
}

/// A procedural surface pattern, numbered as `shaders/include/material.wgsl` switches on it
/// (and as dataset manifests store it).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum Pattern {
    /// One colour, with faint noise.
    Plain = 0,
    /// Fractal noise between the two colours.
    Noise = 1,
    /// Stripes.
    Stripes = 2,
    /// Wood grain.
    Wood = 3,
    /// Tiles with grout.
    Tiles = 4,
    /// A checkerboard.
    Checker = 5,
}

impl Pattern {
    /// Every pattern.
    pub const ALL: [Pattern; 6] = [
        Pattern::Plain,
        Pattern::Noise,
        Pattern::Stripes,
        Pattern::Wood,
        Pattern::Tiles,
        Pattern::Checker,
    ];

    /// The number the shader switches on.
    pub fn code(self) -> u32 {
        self as u32
    }
}

impl serde::Serialize for Pattern {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_u32(self.code())
    }
}

impl<'de> serde::Deserialize<'de> for Pattern {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Pattern, D::Error> {
        let code = u32::deserialize(d)?;
        Pattern::ALL
            .into_iter()
            .find(|p| p.code() == code)
            .ok_or_else(|| serde::de::Error::custom(format!("pattern {code}; expected 0 to 5")))
    }
}

/// A procedural surface material; see `shaders/include/material.wgsl` and [`super::material`].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Material {
    /// Its pattern.
    pub pattern: Pattern,
    /// Pattern cycles per metre (surface coordinates are multiplied by it).
    pub scale: f32,
    /// The pattern's angle, radians.
    pub angle: f32,
    /// First colour, RGB in [0, 1].
    pub color_a: [f32; 3],
    /// Second colour.
    pub color_b: [f32; 3],
}

/// An axis-aligned box: one piece of an object (an object may have several).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Part {
    /// Least corner, metres (room frame).
    pub min: [f32; 3],
    /// Greatest corner.
    pub max: [f32; 3],
    /// Index into [`Room::instances`].
    pub instance: u32,
    /// Index into [`Room::materials`].
    pub material: u32,
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
/// One object: what its parts' pixels are labelled.
pub struct Instance {
    /// Its semantic class.
    pub class: u8,
}

/// A floor rectangle [x0, x1] x [z0, z1].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Rect {
    /// Least x.
    pub x0: f32,
    /// Least z.
    pub z0: f32,
    /// Greatest x.
    pub x1: f32,
    /// Greatest z.
    pub z1: f32,
}

impl Rect {
    /// Whether (x, z) lies inside, at least `margin` from the edges.
    pub fn contains(&self, x: f32, z: f32, margin: f32) -> bool {
        x >= self.x0 + margin
            && x <= self.x1 - margin
            && z >= self.z0 + margin
            && z <= self.z1 - margin
    }
    fn overlaps(&self, o: &Rect) -> bool {
        self.x0 < o.x1 && o.x0 < self.x1 && self.z0 < o.z1 && o.z0 < self.z1
    }
    fn grow(&self, m: f32) -> Rect {
        Rect {
            x0: self.x0 - m,
            z0: self.z0 - m,
            x1: self.x1 + m,
            z1: self.z1 + m,
        }
    }
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
/// A synthetic room: floor plan, furniture as boxes, materials.
pub struct Room {
    /// The seed it was generated from.
    pub seed: u64,
    /// What it is furnished as.
    pub kind: RoomKind,
    /// The floor: one rectangle, or two disjoint ones sharing an edge (L shape).
    pub floor: Vec<Rect>,
    /// Ceiling height, metres.
    pub height: f32,
    /// Every box.
    pub parts: Vec<Part>,
    /// Instance 0 is reserved for "nothing" (what an empty render pixel holds).
    pub instances: Vec<Instance>,
    /// Materials, by index.
    pub materials: Vec<Material>,
    /// Footprints of furniture standing on the floor (cameras keep out of them).
    pub footprints: Vec<Rect>,
    /// How its contents were laid out (absent in manifests of independent rooms).
    #[serde(default, skip_serializing_if = "Layout::is_independent")]
    pub layout: Layout,
    /// With [`Layout::Tied`], the wall the furniture is arranged about (while furnishing).
    #[serde(skip)]
    anchor: Option<plan::Wall>,
}

fn random_color(rng: &mut Rng, lo: f32, hi: f32) -> [f32; 3] {
    let base = rng.range(lo as f64, hi as f64) as f32;
    [0, 1, 2].map(|_| (base + rng.range(-0.25, 0.25) as f32).clamp(0.03, 0.97))
}

impl Room {
    fn material(&mut self, rng: &mut Rng, patterns: &[Pattern], lo: f32, hi: f32) -> u32 {
        let pattern = patterns[rng.below(patterns.len())];
        let a = random_color(rng, lo, hi);
        let b = random_color(rng, lo * 0.5, hi);
        self.materials.push(Material {
            pattern,
            // At most 5 periods per metre: finer patterns alias at s = 64 (a pixel spans ~9 cm at 3 m).
            scale: rng.range(1.0, 5.0) as f32,
            angle: rng.range(0.0, std::f64::consts::PI) as f32,
            color_a: a,
            color_b: b,
        });
        (self.materials.len() - 1) as u32
    }

    fn instance(&mut self, class: u8) -> u32 {
        self.instances.push(Instance { class });
        (self.instances.len() - 1) as u32
    }

    fn part(&mut self, instance: u32, material: u32, min: [f32; 3], max: [f32; 3]) {
        self.parts.push(Part {
            min,
            max,
            instance,
            material,
        });
    }

    /// The room of `seed`, laid out independently.
    pub fn generate(seed: u64) -> Room {
        Room::generate_with(seed, Layout::Independent)
    }

    /// The room of `seed` laid out by `layout`. An independent room draws the same numbers as
    /// before layouts existed, so older datasets reproduce.
    pub fn generate_with(seed: u64, layout: Layout) -> Room {
        let mut rng = Rng::new(seed);
        let kind = [RoomKind::Bedroom, RoomKind::LivingRoom, RoomKind::Office][rng.below(3)];
        let (w, d) = (rng.range(3.0, 8.0) as f32, rng.range(3.0, 8.0) as f32);
        let height = rng.range(2.4, 3.2) as f32;
        let floor = if rng.f64() < 0.35 && w > 4.0 {
            // L: a main rectangle and an extension on its +z side, narrower in x.
            let depth_main = (d * rng.range(0.5, 0.7) as f32).max(3.0);
            let ext_w = (w * rng.range(0.45, 0.7) as f32).max(2.0);
            vec![
                Rect {
                    x0: 0.0,
                    z0: 0.0,
                    x1: w,
                    z1: depth_main,
                },
                Rect {
                    x0: 0.0,
                    z0: depth_main,
                    x1: ext_w,
                    z1: depth_main + (d - depth_main).max(1.8),
                },
            ]
        } else {
            vec![Rect {
                x0: 0.0,
                z0: 0.0,
                x1: w,
                z1: d,
            }]
        };
        let mut room = Room::bare(seed, kind, floor, height);
        if layout == Layout::Tied {
            room.layout = layout;
            room.anchor = Some(room.pick_anchor(&mut rng));
        }
        room.shell(&mut rng);
        room.openings(&mut rng);
        match kind {
            RoomKind::Bedroom => room.bedroom(&mut rng),
            RoomKind::LivingRoom => room.living_room(&mut rng),
            RoomKind::Office => room.office(&mut rng),
        }
        room.wall_decor(&mut rng);
        room.anchor = None;
        room
    }
}

impl Room {
    /// An empty box room [0, w] x [0, height] x [0, d]: floor, ceiling, four walls, nothing else.
    pub fn empty_box(w: f32, d: f32, height: f32) -> Room {
        let mut rng = Rng::new(0);
        let floor = vec![Rect {
            x0: 0.0,
            z0: 0.0,
            x1: w,
            z1: d,
        }];
        let mut room = Room::bare(0, RoomKind::LivingRoom, floor, height);
        room.shell(&mut rng);
        room
    }

    /// A room with its outline and nothing in it yet (instance 0 is "nothing").
    fn bare(seed: u64, kind: RoomKind, floor: Vec<Rect>, height: f32) -> Room {
        Room {
            seed,
            kind,
            floor,
            height,
            parts: Vec::new(),
            instances: vec![Instance { class: 255 }],
            materials: Vec::new(),
            footprints: Vec::new(),
            layout: Layout::Independent,
            anchor: None,
        }
    }
}
