//! Furnishing rules: what each kind of room holds and how each piece is built from boxes.

use super::plan::{Panel, Wall, wall_strip};
use super::{Pattern, Rect, Room, class};
use crate::rng::Rng;

impl Room {
    /// Pictures and a television on the walls.
    pub(super) fn wall_decor(&mut self, rng: &mut Rng) {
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
    pub(super) fn table(&mut self, rng: &mut Rng, f: &Rect, top: f32) {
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
    pub(super) fn chair(&mut self, rng: &mut Rng, x: f32, z: f32) {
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
    pub(super) fn on_top(&mut self, rng: &mut Rng, f: &Rect, y: f32, class: u8) {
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

    /// The walls the room's main piece goes against: a tied room's anchor, else any.
    fn main_walls(&self) -> Vec<Wall> {
        self.walls_tied_by(|_, anchor| vec![*anchor])
    }

    /// A cabinet / wardrobe / shelf against one of `walls`.
    pub(super) fn cabinet(
        &mut self,
        rng: &mut Rng,
        w: f32,
        d: f32,
        h: f32,
        walls: &[Wall],
    ) -> Option<Rect> {
        let (f, _) = self.against_wall_of(rng, w, d, walls)?;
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

    pub(super) fn bedroom(&mut self, rng: &mut Rng) {
        let (bw, bl) = (rng.range(1.0, 1.8) as f32, rng.range(1.9, 2.1) as f32);
        let walls = self.main_walls();
        let mut bed = None;
        if let Some((f, dir)) = self.against_wall_of(rng, bw, bl, &walls) {
            bed = Some(f);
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
        self.cabinet(rng, w, 0.6, h, &self.walls());
        if rng.f64() < 0.5 {
            self.desk_corner(rng, &self.walls());
        }
        let tv_chance = if self.anchor.is_some() { 0.7 } else { 0.4 };
        if rng.f64() < tv_chance {
            self.tv(rng, bed.as_ref());
        }
    }

    pub(super) fn living_room(&mut self, rng: &mut Rng) {
        let sw = rng.range(1.6, 2.4) as f32;
        let walls = self.main_walls();
        let mut sofa = None;
        if let Some((f, dir)) = self.against_wall_of(rng, sw, 0.9, &walls) {
            sofa = Some(f);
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
        if let Some(c) = self.cabinet(rng, w, 0.45, h, &self.walls()) {
            let top = self.parts.last().unwrap().max[1];
            if rng.f64() < 0.5 {
                self.on_top(rng, &c, top, class::LAMP);
            }
        }
        self.tv(rng, sofa.as_ref());
        for _ in 0..1 + rng.below(2) {
            if let Some(f) = self.free_spot(rng, 0.45, 0.45, 0.3) {
                self.chair(rng, (f.x0 + f.x1) / 2.0, (f.z0 + f.z1) / 2.0);
            }
        }
    }

    /// Desks, and cabinets (in a tied office, the desks along the anchor and the cabinets
    /// facing them).
    pub(super) fn office(&mut self, rng: &mut Rng) {
        let desk_walls = self.main_walls();
        let cabinet_walls = self.walls_tied_by(Room::walls_opposite);
        for _ in 0..1 + rng.below(3) {
            self.desk_corner(rng, &desk_walls);
        }
        for _ in 0..1 + rng.below(2) {
            let (w, h) = (rng.range(0.8, 1.6) as f32, rng.range(1.0, 2.0) as f32);
            self.cabinet(rng, w, 0.45, h, &cabinet_walls);
        }
    }

    /// A desk against one of `walls` with a chair in front and a computer or lamp on it.
    pub(super) fn desk_corner(&mut self, rng: &mut Rng, walls: &[Wall]) {
        let (w, d) = (rng.range(1.0, 1.6) as f32, rng.range(0.6, 0.8) as f32);
        if let Some((f, dir)) = self.against_wall_of(rng, w, d, walls) {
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

    /// A television on a wall; in a tied room, across from `facing` (the sofa, the bed).
    pub(super) fn tv(&mut self, rng: &mut Rng, facing: Option<&Rect>) {
        let m = self.material(rng, &[Pattern::Plain], 0.02, 0.15);
        let w = rng.range(0.8, 1.4) as f32;
        let y0 = rng.range(0.9, 1.3) as f32;
        let panel = Panel {
            class: class::TELEVISION,
            material: m,
            width: w,
            y0,
            y1: y0 + w * 0.58,
            depth: 0.06,
            gap: 0.0,
        };
        match (self.anchor, facing) {
            (Some(anchor), Some(f)) => self.panel_facing(rng, &anchor, f, &panel),
            _ => {
                self.wall_panel(rng, &panel);
            }
        }
    }
}
