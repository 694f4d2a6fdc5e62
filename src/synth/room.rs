//! Procedural rooms, deterministic from a seed (DESIGN.md §5): rectangular and L-shaped
//! bedrooms, living rooms and offices built from axis-aligned boxes, with doors, windows,
//! curtains and furniture of the 15 classes placed by simple rules, every surface with a
//! procedural material, every object with an instance id.
//!
//! Room frame: y up, floor at y = 0, x and z horizontal, metres.

use crate::rng::Rng;

/// The 15 semantic classes of DESIGN.md §3, in order.
pub const CLASSES: [&str; 15] = [
    "ceiling",
    "wall",
    "floor",
    "window",
    "bed",
    "door",
    "cabinet",
    "chair",
    "sofa",
    "television",
    "table",
    "object",
    "computer",
    "lamp",
    "curtain",
];

pub mod class {
    pub const CEILING: u8 = 0;
    pub const WALL: u8 = 1;
    pub const FLOOR: u8 = 2;
    pub const WINDOW: u8 = 3;
    pub const BED: u8 = 4;
    pub const DOOR: u8 = 5;
    pub const CABINET: u8 = 6;
    pub const CHAIR: u8 = 7;
    pub const SOFA: u8 = 8;
    pub const TELEVISION: u8 = 9;
    pub const TABLE: u8 = 10;
    pub const OBJECT: u8 = 11;
    pub const COMPUTER: u8 = 12;
    pub const LAMP: u8 = 13;
    pub const CURTAIN: u8 = 14;
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoomKind {
    Bedroom,
    LivingRoom,
    Office,
}

/// A procedural surface pattern, numbered as `shaders/include/material.wgsl` switches on it
/// (and as dataset manifests store it).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum Pattern {
    Plain = 0,
    Noise = 1,
    Stripes = 2,
    Wood = 3,
    Tiles = 4,
    Checker = 5,
}

impl Pattern {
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
    pub pattern: Pattern,
    pub scale: f32,
    pub angle: f32,
    pub color_a: [f32; 3],
    pub color_b: [f32; 3],
}

/// An axis-aligned box: one piece of an object (an object may have several).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Part {
    pub min: [f32; 3],
    pub max: [f32; 3],
    /// Index into [`Room::instances`].
    pub instance: u32,
    pub material: u32,
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Instance {
    pub class: u8,
}

impl Wall {
    /// The floor rectangle `width` long from `at` along the wall, from `gap` to `gap + depth`
    /// off it into the room.
    fn strip(&self, at: f32, width: f32, gap: f32, depth: f32) -> Rect {
        let near = self.fixed + self.inward * gap;
        let far = self.fixed + self.inward * (gap + depth);
        let (lo, hi) = (near.min(far), near.max(far));
        if self.along_x {
            Rect {
                x0: at,
                x1: at + width,
                z0: lo,
                z1: hi,
            }
        } else {
            Rect {
                x0: lo,
                x1: hi,
                z0: at,
                z1: at + width,
            }
        }
    }
}

/// A floor rectangle [x0, x1] x [z0, z1].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Rect {
    pub x0: f32,
    pub z0: f32,
    pub x1: f32,
    pub z1: f32,
}

impl Rect {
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
pub struct Room {
    pub seed: u64,
    pub kind: RoomKind,
    /// The floor: one rectangle, or two disjoint ones sharing an edge (L shape).
    pub floor: Vec<Rect>,
    pub height: f32,
    pub parts: Vec<Part>,
    /// Instance 0 is reserved for "nothing" (what an empty render pixel holds).
    pub instances: Vec<Instance>,
    pub materials: Vec<Material>,
    /// Footprints of furniture standing on the floor (cameras keep out of them).
    pub footprints: Vec<Rect>,
}

/// One wall segment of the floor outline, with the direction into the room.
#[derive(Clone, Copy, Debug)]
struct Wall {
    /// Along x (true: z is fixed) or along z.
    along_x: bool,
    fixed: f32,
    from: f32,
    to: f32,
    /// +1 or -1: the side of `fixed` the room is on.
    inward: f32,
}

const WALL_THICKNESS: f32 = 0.1;

/// A flat thing on a wall (door, window, picture, television, curtain): `width` wide, from
/// height `y0` to `y1`, `depth` thick, standing `gap` off the wall.
#[derive(Clone, Copy, Debug)]
struct Panel {
    class: u8,
    material: u32,
    width: f32,
    y0: f32,
    y1: f32,
    depth: f32,
    gap: f32,
}

/// The strip of footprint `f` of width `w` on the side of the wall it stands against
/// (`inward` points from that wall into the room): a headboard, a sofa's back.
fn wall_strip(f: &Rect, inward: (f32, f32), w: f32) -> Rect {
    match inward {
        (0.0, dz) if dz > 0.0 => Rect { z1: f.z0 + w, ..*f },
        (0.0, _) => Rect { z0: f.z1 - w, ..*f },
        (dx, _) if dx > 0.0 => Rect { x1: f.x0 + w, ..*f },
        _ => Rect { x0: f.x1 - w, ..*f },
    }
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

    /// The floor outline's wall segments (for an L: the 6 edges of the union).
    fn walls(&self) -> Vec<Wall> {
        let r = self.floor[0];
        if self.floor.len() == 1 {
            return vec![
                Wall {
                    along_x: true,
                    fixed: r.z0,
                    from: r.x0,
                    to: r.x1,
                    inward: 1.0,
                },
                Wall {
                    along_x: true,
                    fixed: r.z1,
                    from: r.x0,
                    to: r.x1,
                    inward: -1.0,
                },
                Wall {
                    along_x: false,
                    fixed: r.x0,
                    from: r.z0,
                    to: r.z1,
                    inward: 1.0,
                },
                Wall {
                    along_x: false,
                    fixed: r.x1,
                    from: r.z0,
                    to: r.z1,
                    inward: -1.0,
                },
            ];
        }
        // L: floor[0] = [x0,x1]x[z0,z1]; floor[1] = [x0,xm]x[z1,z2] on its +z side.
        let e = self.floor[1];
        vec![
            Wall {
                along_x: true,
                fixed: r.z0,
                from: r.x0,
                to: r.x1,
                inward: 1.0,
            },
            Wall {
                along_x: false,
                fixed: r.x1,
                from: r.z0,
                to: r.z1,
                inward: -1.0,
            },
            Wall {
                along_x: true,
                fixed: r.z1,
                from: e.x1,
                to: r.x1,
                inward: -1.0,
            },
            Wall {
                along_x: false,
                fixed: e.x1,
                from: e.z0,
                to: e.z1,
                inward: -1.0,
            },
            Wall {
                along_x: true,
                fixed: e.z1,
                from: e.x0,
                to: e.x1,
                inward: -1.0,
            },
            Wall {
                along_x: false,
                fixed: r.x0,
                from: r.z0,
                to: e.z1,
                inward: 1.0,
            },
        ]
    }

    /// Whether the square of half-side `margin` around (x, z) lies on the floor. Testing its
    /// corners is exact for a rectangle or an L, whose notch reaches the outline.
    pub fn inside(&self, x: f32, z: f32, margin: f32) -> bool {
        let on_floor = |x: f32, z: f32| self.floor.iter().any(|r| r.contains(x, z, 0.0));
        [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)]
            .iter()
            .all(|(sx, sz)| on_floor(x + sx * margin, z + sz * margin))
    }

    fn footprint_free(&self, f: &Rect) -> bool {
        let corners_in = [(f.x0, f.z0), (f.x0, f.z1), (f.x1, f.z0), (f.x1, f.z1)]
            .iter()
            .all(|&(x, z)| self.inside(x, z, 0.0));
        // The notch of an L could still cut a long footprint between its corners.
        let centre_in = self.inside((f.x0 + f.x1) / 2.0, (f.z0 + f.z1) / 2.0, 0.0);
        let corners_in = corners_in && centre_in;
        corners_in && !self.footprints.iter().any(|o| o.overlaps(&f.grow(0.05)))
    }

    /// Tries to place an object of footprint `w x d` (along the wall x across) against a random
    /// wall; returns the footprint and the wall's inward direction as (dx, dz).
    fn against_wall(&mut self, rng: &mut Rng, w: f32, d: f32) -> Option<(Rect, (f32, f32))> {
        let walls = self.walls();
        for _ in 0..40 {
            let wall = walls[rng.below(walls.len())];
            if wall.to - wall.from < w + 0.2 {
                continue;
            }
            let at = rng.range((wall.from + 0.1) as f64, (wall.to - w - 0.1) as f64) as f32;
            let f = wall.strip(at, w, 0.01, d);
            if self.footprint_free(&f) {
                let dir = if wall.along_x {
                    (0.0, wall.inward)
                } else {
                    (wall.inward, 0.0)
                };
                return Some((f, dir));
            }
        }
        None
    }

    /// A free footprint anywhere on the floor, at least `margin` from the walls.
    fn free_spot(&mut self, rng: &mut Rng, w: f32, d: f32, margin: f32) -> Option<Rect> {
        let (x0, z0, x1, z1) = self.bounds();
        for _ in 0..40 {
            let x = rng.range(x0 as f64, (x1 - w) as f64) as f32;
            let z = rng.range(z0 as f64, (z1 - d) as f64) as f32;
            let f = Rect {
                x0: x,
                z0: z,
                x1: x + w,
                z1: z + d,
            };
            if self.footprint_free(&f.grow(margin)) {
                return Some(f);
            }
        }
        None
    }

    pub fn bounds(&self) -> (f32, f32, f32, f32) {
        let mut b = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
        for r in &self.floor {
            b = (b.0.min(r.x0), b.1.min(r.z0), b.2.max(r.x1), b.3.max(r.z1));
        }
        b
    }

    /// A box on footprint `f` from height y0 to y1.
    fn block(&mut self, instance: u32, material: u32, f: &Rect, y0: f32, y1: f32) {
        self.part(instance, material, [f.x0, y0, f.z0], [f.x1, y1, f.z1]);
    }

    /// A panel on a wall (door, window, picture, television, curtain): `w` wide, from height y0
    /// to y1, `depth` thick, standing `gap` off the wall.
    fn wall_panel(&mut self, rng: &mut Rng, panel: &Panel) -> Option<(Wall, f32)> {
        let w = panel.width;
        let walls = self.walls();
        for _ in 0..30 {
            let wall = walls[rng.below(walls.len())];
            if wall.to - wall.from < w + 0.3 {
                continue;
            }
            let at = rng.range((wall.from + 0.15) as f64, (wall.to - w - 0.15) as f64) as f32;
            if self.panel_at(wall, at, panel) {
                return Some((wall, at));
            }
        }
        None
    }

    fn panel_at(&mut self, wall: Wall, at: f32, panel: &Panel) -> bool {
        let Panel {
            class,
            material,
            width: w,
            y0,
            y1,
            depth,
            gap,
        } = *panel;
        let f = wall.strip(at, w, gap, depth);
        // Panels must not overlap each other or furniture near the wall at their height.
        let clash = self.parts.iter().any(|p| {
            let cls = self.instances[p.instance as usize].class;
            cls != class::WALL
                && cls != class::FLOOR
                && cls != class::CEILING
                && p.min[1] < y1
                && y0 < p.max[1]
                && Rect {
                    x0: p.min[0],
                    z0: p.min[2],
                    x1: p.max[0],
                    z1: p.max[2],
                }
                .overlaps(&f.grow(0.05))
        });
        if clash {
            return false;
        }
        let inst = self.instance(class);
        self.block(inst, material, &f, y0, y1);
        true
    }

    pub fn generate(seed: u64) -> Room {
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
        let mut room = Room {
            seed,
            kind,
            floor,
            height,
            parts: Vec::new(),
            instances: vec![Instance { class: 255 }],
            materials: Vec::new(),
            footprints: Vec::new(),
        };
        room.shell(&mut rng);
        room.openings(&mut rng);
        match kind {
            RoomKind::Bedroom => room.bedroom(&mut rng),
            RoomKind::LivingRoom => room.living_room(&mut rng),
            RoomKind::Office => room.office(&mut rng),
        }
        room.wall_decor(&mut rng);
        room
    }

    /// Floor, ceiling and walls.
    fn shell(&mut self, rng: &mut Rng) {
        let h = self.height;
        let floor_m = self.material(
            rng,
            &[
                Pattern::Wood,
                Pattern::Tiles,
                Pattern::Checker,
                Pattern::Noise,
            ],
            0.2,
            0.7,
        );
        let ceiling_m = self.material(rng, &[Pattern::Plain, Pattern::Noise], 0.75, 0.95);
        let wall_m = self.material(
            rng,
            &[
                Pattern::Plain,
                Pattern::Noise,
                Pattern::Stripes,
                Pattern::Tiles,
            ],
            0.45,
            0.9,
        );
        let (floor, ceiling, wall) = (
            self.instance(class::FLOOR),
            self.instance(class::CEILING),
            self.instance(class::WALL),
        );
        for r in self.floor.clone() {
            self.block(floor, floor_m, &r, -WALL_THICKNESS, 0.0);
            self.block(ceiling, ceiling_m, &r, h, h + WALL_THICKNESS);
        }
        for wl in self.walls() {
            let (a, b) = (wl.fixed, wl.fixed - wl.inward * WALL_THICKNESS);
            let (lo, hi) = (a.min(b), a.max(b));
            let (from, to) = (wl.from - WALL_THICKNESS, wl.to + WALL_THICKNESS);
            let f = if wl.along_x {
                Rect {
                    x0: from,
                    x1: to,
                    z0: lo,
                    z1: hi,
                }
            } else {
                Rect {
                    x0: lo,
                    x1: hi,
                    z0: from,
                    z1: to,
                }
            };
            self.block(wall, wall_m, &f, -WALL_THICKNESS, h + WALL_THICKNESS);
        }
    }

    /// Doors, windows and curtains beside the windows.
    fn openings(&mut self, rng: &mut Rng) {
        for _ in 0..1 + rng.below(2) {
            let m = self.material(
                rng,
                &[Pattern::Wood, Pattern::Plain, Pattern::Stripes],
                0.3,
                0.8,
            );
            let walls = self.walls();
            for _ in 0..30 {
                let wall = walls[rng.below(walls.len())];
                if wall.to - wall.from < 1.3 {
                    continue;
                }
                let at = rng.range((wall.from + 0.15) as f64, (wall.to - 1.05) as f64) as f32;
                // The door's swing must stay clear of furniture and of other doors' swings.
                let swing = wall.strip(at, 0.9, 0.01, 0.99);
                if self.footprint_free(&swing)
                    && self.panel_at(
                        wall,
                        at,
                        &Panel {
                            class: class::DOOR,
                            material: m,
                            width: 0.9,
                            y0: 0.0,
                            y1: 2.05,
                            depth: 0.04,
                            gap: 0.0,
                        },
                    )
                {
                    self.footprints.push(swing);
                    break;
                }
            }
        }
        for _ in 0..rng.below(3) {
            let m = self.material(rng, &[Pattern::Plain, Pattern::Noise], 0.6, 0.95);
            let w = rng.range(0.8, 1.6) as f32;
            let sill = rng.range(0.8, 1.0) as f32;
            let top = (sill + rng.range(1.0, 1.4) as f32).min(self.height - 0.2);
            if let Some((wall, at)) = self.wall_panel(
                rng,
                &Panel {
                    class: class::WINDOW,
                    material: m,
                    width: w,
                    y0: sill,
                    y1: top,
                    depth: 0.03,
                    gap: 0.0,
                },
            ) {
                let cm = self.material(
                    rng,
                    &[Pattern::Stripes, Pattern::Noise, Pattern::Plain],
                    0.2,
                    0.9,
                );
                let ctop = (top + 0.25).min(self.height - 0.05);
                for side in [at - 0.45, at + w + 0.05] {
                    self.panel_at(
                        wall,
                        side,
                        &Panel {
                            class: class::CURTAIN,
                            material: cm,
                            width: 0.4,
                            y0: 0.1,
                            y1: ctop,
                            depth: 0.06,
                            gap: 0.05,
                        },
                    );
                }
            }
        }
    }

    /// Pictures and a television on the walls.
    fn wall_decor(&mut self, rng: &mut Rng) {
        for _ in 0..rng.below(4) {
            let m = self.material(
                rng,
                &[Pattern::Noise, Pattern::Stripes, Pattern::Checker],
                0.1,
                0.9,
            );
            let (w, hgt) = (rng.range(0.3, 1.0) as f32, rng.range(0.3, 0.8) as f32);
            let y0 = rng.range(1.2, 1.6) as f32;
            self.wall_panel(
                rng,
                &Panel {
                    class: class::OBJECT,
                    material: m,
                    width: w,
                    y0,
                    y1: y0 + hgt,
                    depth: 0.03,
                    gap: 0.0,
                },
            );
        }
    }

    /// A table: top and four legs, one instance.
    fn table(&mut self, rng: &mut Rng, f: &Rect, top: f32) {
        let m = self.material(
            rng,
            &[Pattern::Wood, Pattern::Plain, Pattern::Noise],
            0.2,
            0.8,
        );
        let inst = self.instance(class::TABLE);
        self.block(inst, m, f, top - 0.04, top);
        let l = 0.05;
        for (x, z) in [
            (f.x0, f.z0),
            (f.x1 - l, f.z0),
            (f.x0, f.z1 - l),
            (f.x1 - l, f.z1 - l),
        ] {
            self.block(
                inst,
                m,
                &Rect {
                    x0: x,
                    z0: z,
                    x1: x + l,
                    z1: z + l,
                },
                0.0,
                top - 0.04,
            );
        }
        self.footprints.push(*f);
    }

    /// A chair beside a footprint, facing it.
    fn chair(&mut self, rng: &mut Rng, x: f32, z: f32) {
        let s = 0.45;
        let f = Rect {
            x0: x - s / 2.0,
            z0: z - s / 2.0,
            x1: x + s / 2.0,
            z1: z + s / 2.0,
        };
        if !self.footprint_free(&f) {
            return;
        }
        let m = self.material(
            rng,
            &[Pattern::Plain, Pattern::Noise, Pattern::Wood],
            0.1,
            0.8,
        );
        let inst = self.instance(class::CHAIR);
        self.block(inst, m, &f, 0.0, 0.45);
        let back_side = rng.below(4);
        let b = match back_side {
            0 => Rect {
                z1: f.z0 + 0.06,
                ..f
            },
            1 => Rect {
                z0: f.z1 - 0.06,
                ..f
            },
            2 => Rect {
                x1: f.x0 + 0.06,
                ..f
            },
            _ => Rect {
                x0: f.x1 - 0.06,
                ..f
            },
        };
        self.block(inst, m, &b, 0.45, 0.9);
        self.footprints.push(f);
    }

    /// Small things on a surface: a lamp, a computer, boxes.
    fn on_top(&mut self, rng: &mut Rng, f: &Rect, y: f32, class: u8) {
        let (cx, cz) = (
            rng.range((f.x0 + 0.15) as f64, (f.x1 - 0.15).max(f.x0 + 0.16) as f64) as f32,
            rng.range((f.z0 + 0.15) as f64, (f.z1 - 0.15).max(f.z0 + 0.16) as f64) as f32,
        );
        let m = self.material(
            rng,
            &[Pattern::Plain, Pattern::Noise, Pattern::Stripes],
            0.1,
            0.95,
        );
        let inst = self.instance(class);
        match class {
            class::LAMP => {
                self.block(
                    inst,
                    m,
                    &Rect {
                        x0: cx - 0.02,
                        z0: cz - 0.02,
                        x1: cx + 0.02,
                        z1: cz + 0.02,
                    },
                    y,
                    y + 0.35,
                );
                self.block(
                    inst,
                    m,
                    &Rect {
                        x0: cx - 0.13,
                        z0: cz - 0.13,
                        x1: cx + 0.13,
                        z1: cz + 0.13,
                    },
                    y + 0.35,
                    y + 0.55,
                );
            }
            class::COMPUTER => {
                self.block(
                    inst,
                    m,
                    &Rect {
                        x0: cx - 0.1,
                        z0: cz - 0.08,
                        x1: cx + 0.1,
                        z1: cz + 0.08,
                    },
                    y,
                    y + 0.1,
                );
                self.block(
                    inst,
                    m,
                    &Rect {
                        x0: cx - 0.25,
                        z0: cz - 0.02,
                        x1: cx + 0.25,
                        z1: cz + 0.02,
                    },
                    y + 0.1,
                    y + 0.45,
                );
            }
            _ => {
                let s = rng.range(0.08, 0.25) as f32;
                self.block(
                    inst,
                    m,
                    &Rect {
                        x0: cx - s / 2.0,
                        z0: cz - s / 2.0,
                        x1: cx + s / 2.0,
                        z1: cz + s / 2.0,
                    },
                    y,
                    y + s,
                );
            }
        }
    }

    /// A cabinet / wardrobe / shelf against a wall.
    fn cabinet(&mut self, rng: &mut Rng, w: f32, d: f32, h: f32) -> Option<Rect> {
        let (f, _) = self.against_wall(rng, w, d)?;
        let m = self.material(
            rng,
            &[Pattern::Wood, Pattern::Plain, Pattern::Stripes],
            0.2,
            0.85,
        );
        let inst = self.instance(class::CABINET);
        self.block(inst, m, &f, 0.0, h);
        self.footprints.push(f);
        Some(f)
    }

    fn bedroom(&mut self, rng: &mut Rng) {
        let (bw, bl) = (rng.range(1.0, 1.8) as f32, rng.range(1.9, 2.1) as f32);
        if let Some((f, dir)) = self.against_wall(rng, bw, bl) {
            let m = self.material(
                rng,
                &[
                    Pattern::Noise,
                    Pattern::Stripes,
                    Pattern::Checker,
                    Pattern::Plain,
                ],
                0.3,
                0.95,
            );
            let inst = self.instance(class::BED);
            self.block(inst, m, &f, 0.0, 0.5);
            let head = wall_strip(&f, dir, 0.08);
            self.block(inst, m, &head, 0.5, 1.1);
            self.footprints.push(f);
            // Nightstands beside the head end, against the same wall.
            for side in [-1.0f32, 1.0] {
                let ns = if dir.0 == 0.0 {
                    let x = if side < 0.0 { f.x0 - 0.5 } else { f.x1 + 0.05 };
                    let z = if dir.1 > 0.0 { f.z0 } else { f.z1 - 0.4 };
                    Rect {
                        x0: x,
                        x1: x + 0.45,
                        z0: z,
                        z1: z + 0.4,
                    }
                } else {
                    let z = if side < 0.0 { f.z0 - 0.5 } else { f.z1 + 0.05 };
                    let x = if dir.0 > 0.0 { f.x0 } else { f.x1 - 0.4 };
                    Rect {
                        z0: z,
                        z1: z + 0.45,
                        x0: x,
                        x1: x + 0.4,
                    }
                };
                if self.footprint_free(&ns) {
                    let m = self.material(rng, &[Pattern::Wood, Pattern::Plain], 0.2, 0.8);
                    let inst = self.instance(class::CABINET);
                    self.block(inst, m, &ns, 0.0, 0.55);
                    self.footprints.push(ns);
                    if rng.f64() < 0.7 {
                        self.on_top(rng, &ns, 0.55, class::LAMP);
                    }
                }
            }
        }
        let (w, h) = (rng.range(1.0, 2.0) as f32, rng.range(1.8, 2.2) as f32);
        self.cabinet(rng, w, 0.6, h);
        if rng.f64() < 0.5 {
            self.desk_corner(rng);
        }
        if rng.f64() < 0.4 {
            self.tv(rng);
        }
    }

    fn living_room(&mut self, rng: &mut Rng) {
        let sw = rng.range(1.6, 2.4) as f32;
        if let Some((f, dir)) = self.against_wall(rng, sw, 0.9) {
            let m = self.material(
                rng,
                &[Pattern::Noise, Pattern::Plain, Pattern::Checker],
                0.15,
                0.85,
            );
            let inst = self.instance(class::SOFA);
            self.block(inst, m, &f, 0.0, 0.45);
            self.block(inst, m, &wall_strip(&f, dir, 0.2), 0.45, 0.85);
            self.footprints.push(f);
        }
        let (w, d) = (rng.range(0.8, 1.2) as f32, rng.range(0.5, 0.8) as f32);
        if let Some(f) = self.free_spot(rng, w, d, 0.4) {
            self.table(rng, &f, 0.45);
            for _ in 0..rng.below(3) {
                self.on_top(rng, &f, 0.45, class::OBJECT);
            }
        }
        let (w, h) = (rng.range(0.8, 1.6) as f32, rng.range(0.5, 0.9) as f32);
        if let Some(c) = self.cabinet(rng, w, 0.45, h) {
            let top = self.parts.last().unwrap().max[1];
            if rng.f64() < 0.5 {
                self.on_top(rng, &c, top, class::LAMP);
            }
        }
        self.tv(rng);
        for _ in 0..1 + rng.below(2) {
            if let Some(f) = self.free_spot(rng, 0.45, 0.45, 0.3) {
                self.chair(rng, (f.x0 + f.x1) / 2.0, (f.z0 + f.z1) / 2.0);
            }
        }
    }

    fn office(&mut self, rng: &mut Rng) {
        for _ in 0..1 + rng.below(3) {
            self.desk_corner(rng);
        }
        for _ in 0..1 + rng.below(2) {
            let (w, h) = (rng.range(0.8, 1.6) as f32, rng.range(1.0, 2.0) as f32);
            self.cabinet(rng, w, 0.45, h);
        }
    }

    /// A desk against a wall with a chair in front and a computer or lamp on it.
    fn desk_corner(&mut self, rng: &mut Rng) {
        let (w, d) = (rng.range(1.0, 1.6) as f32, rng.range(0.6, 0.8) as f32);
        if let Some((f, dir)) = self.against_wall(rng, w, d) {
            self.table(rng, &f, 0.75);
            let thing = if rng.f64() < 0.7 {
                class::COMPUTER
            } else {
                class::LAMP
            };
            self.on_top(rng, &f, 0.75, thing);
            if rng.f64() < 0.5 {
                self.on_top(rng, &f, 0.75, class::OBJECT);
            }
            let (cx, cz) = (
                (f.x0 + f.x1) / 2.0 + dir.0 * (d / 2.0 + 0.35),
                (f.z0 + f.z1) / 2.0 + dir.1 * (d / 2.0 + 0.35),
            );
            self.chair(rng, cx, cz);
        }
    }

    fn tv(&mut self, rng: &mut Rng) {
        let m = self.material(rng, &[Pattern::Plain], 0.02, 0.15);
        let w = rng.range(0.8, 1.4) as f32;
        let y0 = rng.range(0.9, 1.3) as f32;
        self.wall_panel(
            rng,
            &Panel {
                class: class::TELEVISION,
                material: m,
                width: w,
                y0,
                y1: y0 + w * 0.58,
                depth: 0.06,
                gap: 0.0,
            },
        );
    }
}

impl Room {
    /// An empty box room [0, w] x [0, height] x [0, d]: floor, ceiling, four walls, nothing else.
    pub fn empty_box(w: f32, d: f32, height: f32) -> Room {
        let mut rng = Rng::new(0);
        let mut room = Room {
            seed: 0,
            kind: RoomKind::LivingRoom,
            floor: vec![Rect {
                x0: 0.0,
                z0: 0.0,
                x1: w,
                z1: d,
            }],
            height,
            parts: Vec::new(),
            instances: vec![Instance { class: 255 }],
            materials: Vec::new(),
            footprints: Vec::new(),
        };
        room.shell(&mut rng);
        room
    }
}
