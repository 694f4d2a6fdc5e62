//! Floor plans: the outline's walls, where things fit on the floor and on the walls, and the
//! shell (floor, ceiling, walls) with its doors, windows and curtains.

use super::{Pattern, Rect, Room, class};
use crate::rng::Rng;

/// One wall segment of the floor outline, with the direction into the room.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Wall {
    /// Along x (true: z is fixed) or along z.
    pub(super) along_x: bool,
    pub(super) fixed: f32,
    pub(super) from: f32,
    pub(super) to: f32,
    /// +1 or -1: the side of `fixed` the room is on.
    pub(super) inward: f32,
}

pub(super) const WALL_THICKNESS: f32 = 0.1;

impl Wall {
    /// The floor rectangle `width` long from `at` along the wall, from `gap` to `gap + depth`
    /// off it into the room.
    pub(super) fn strip(&self, at: f32, width: f32, gap: f32, depth: f32) -> Rect {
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

/// A flat thing on a wall (door, window, picture, television, curtain): `width` wide, from
/// height `y0` to `y1`, `depth` thick, standing `gap` off the wall.
#[derive(Clone, Copy, Debug)]
pub(super) struct Panel {
    pub(super) class: u8,
    pub(super) material: u32,
    pub(super) width: f32,
    pub(super) y0: f32,
    pub(super) y1: f32,
    pub(super) depth: f32,
    pub(super) gap: f32,
}

/// The strip of footprint `f` of width `w` on the side of the wall it stands against
/// (`inward` points from that wall into the room): a headboard, a sofa's back.
pub(super) fn wall_strip(f: &Rect, inward: (f32, f32), w: f32) -> Rect {
    match inward {
        (0.0, dz) if dz > 0.0 => Rect { z1: f.z0 + w, ..*f },
        (0.0, _) => Rect { z0: f.z1 - w, ..*f },
        (dx, _) if dx > 0.0 => Rect { x1: f.x0 + w, ..*f },
        _ => Rect { x0: f.x1 - w, ..*f },
    }
}

impl Room {
    /// The floor outline's wall segments (for an L: the 6 edges of the union).
    pub(super) fn walls(&self) -> Vec<Wall> {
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

    pub(super) fn footprint_free(&self, f: &Rect) -> bool {
        let corners_in = [(f.x0, f.z0), (f.x0, f.z1), (f.x1, f.z0), (f.x1, f.z1)]
            .iter()
            .all(|&(x, z)| self.inside(x, z, 0.0));
        // The notch of an L could still cut a long footprint between its corners.
        let centre_in = self.inside((f.x0 + f.x1) / 2.0, (f.z0 + f.z1) / 2.0, 0.0);
        let corners_in = corners_in && centre_in;
        corners_in && !self.footprints.iter().any(|o| o.overlaps(&f.grow(0.05)))
    }

    /// Tries to place an object of footprint `w x d` (along the wall x across) against one of
    /// `walls`, drawn at random; returns the footprint and the wall's inward direction as
    /// (dx, dz).
    pub(super) fn against_wall_of(
        &mut self,
        rng: &mut Rng,
        w: f32,
        d: f32,
        walls: &[Wall],
    ) -> Option<(Rect, (f32, f32))> {
        if walls.is_empty() {
            return None;
        }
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
    pub(super) fn free_spot(&mut self, rng: &mut Rng, w: f32, d: f32, margin: f32) -> Option<Rect> {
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

    /// The floor's bounding box, (x0, z0, x1, z1).
    pub fn bounds(&self) -> (f32, f32, f32, f32) {
        let mut b = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
        for r in &self.floor {
            b = (b.0.min(r.x0), b.1.min(r.z0), b.2.max(r.x1), b.3.max(r.z1));
        }
        b
    }

    /// A box on footprint `f` from height y0 to y1.
    pub(super) fn block(&mut self, instance: u32, material: u32, f: &Rect, y0: f32, y1: f32) {
        self.part(instance, material, [f.x0, y0, f.z0], [f.x1, y1, f.z1]);
    }

    /// A panel on a wall (door, window, picture, television, curtain): `w` wide, from height y0
    /// to y1, `depth` thick, standing `gap` off the wall.
    pub(super) fn wall_panel(&mut self, rng: &mut Rng, panel: &Panel) -> Option<(Wall, f32)> {
        let walls = self.walls();
        self.wall_panel_of(rng, panel, &walls)
    }

    /// [`Room::wall_panel`] on one of `walls`.
    pub(super) fn wall_panel_of(
        &mut self,
        rng: &mut Rng,
        panel: &Panel,
        walls: &[Wall],
    ) -> Option<(Wall, f32)> {
        let w = panel.width;
        if walls.is_empty() {
            return None;
        }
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

    pub(super) fn panel_at(&mut self, wall: Wall, at: f32, panel: &Panel) -> bool {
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

    /// A tied room's anchor: a wall drawn among those long enough for a sofa or a bed (the
    /// longest if none is).
    pub(super) fn pick_anchor(&self, rng: &mut Rng) -> Wall {
        let walls = self.walls();
        let long: Vec<Wall> = walls
            .iter()
            .copied()
            .filter(|w| w.to - w.from >= 2.8)
            .collect();
        if long.is_empty() {
            let longest = walls
                .iter()
                .max_by(|a, b| (a.to - a.from).total_cmp(&(b.to - b.from)));
            return *longest.expect("an outline has walls");
        }
        long[rng.below(long.len())]
    }

    /// In a tied room, the walls `tie` picks about its anchor; in any other, every wall.
    pub(super) fn walls_tied_by(&self, tie: impl Fn(&Room, &Wall) -> Vec<Wall>) -> Vec<Wall> {
        match self.anchor {
            Some(anchor) => tie(self, &anchor),
            None => self.walls(),
        }
    }

    /// The walls facing `wall` across the room.
    pub(super) fn walls_opposite(&self, wall: &Wall) -> Vec<Wall> {
        self.walls()
            .into_iter()
            .filter(|w| w.along_x == wall.along_x && w.inward == -wall.inward)
            .collect()
    }

    /// The walls at right angles to `wall`.
    pub(super) fn walls_beside(&self, wall: &Wall) -> Vec<Wall> {
        self.walls()
            .into_iter()
            .filter(|w| w.along_x != wall.along_x)
            .collect()
    }

    /// A panel on a wall opposite `anchor`, centred across from footprint `f` (a television
    /// facing the sofa) where it fits, else anywhere on those walls.
    pub(super) fn panel_facing(&mut self, rng: &mut Rng, anchor: &Wall, f: &Rect, panel: &Panel) {
        let centre = if anchor.along_x {
            (f.x0 + f.x1) / 2.0
        } else {
            (f.z0 + f.z1) / 2.0
        };
        let w = panel.width;
        let opposite = self.walls_opposite(anchor);
        for shift in [0.0f32, 0.3, -0.3, 0.6, -0.6] {
            let at = centre - w / 2.0 + shift;
            let fits = |wall: &&Wall| at >= wall.from + 0.15 && at + w <= wall.to - 0.15;
            if let Some(wall) = opposite.iter().find(fits).copied()
                && self.panel_at(wall, at, panel)
            {
                return;
            }
        }
        self.wall_panel_of(rng, panel, &opposite);
    }

    /// Floor, ceiling and walls.
    pub(super) fn shell(&mut self, rng: &mut Rng) {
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
        // A tied room's anchor wall is often of its own material, as accent walls are.
        let anchor_m = match self.anchor {
            Some(_) if rng.f64() < 0.75 => self.material(
                rng,
                &[
                    Pattern::Plain,
                    Pattern::Noise,
                    Pattern::Stripes,
                    Pattern::Tiles,
                    Pattern::Wood,
                ],
                0.15,
                0.85,
            ),
            _ => wall_m,
        };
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
            let m = if Some(wl) == self.anchor {
                anchor_m
            } else {
                wall_m
            };
            self.block(wall, m, &f, -WALL_THICKNESS, h + WALL_THICKNESS);
        }
    }

    /// Doors, windows and curtains beside the windows.
    pub(super) fn openings(&mut self, rng: &mut Rng) {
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
        // A tied room's windows are on the side walls, off the anchor and the wall facing it.
        let window_walls = self.walls_tied_by(Room::walls_beside);
        for _ in 0..rng.below(3) {
            let m = self.material(rng, &[Pattern::Plain, Pattern::Noise], 0.6, 0.95);
            let w = rng.range(0.8, 1.6) as f32;
            let sill = rng.range(0.8, 1.0) as f32;
            let top = (sill + rng.range(1.0, 1.4) as f32).min(self.height - 0.2);
            if let Some((wall, at)) = self.wall_panel_of(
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
                &window_walls,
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
}
