//! A frame taken through a lens with distortion, resampled to what a pinhole camera with the
//! same intrinsics sees: the rest of relpose (resampling into the cube map, clouds, features)
//! assumes pinhole rays.

use super::Frame;
use crate::error::{Error, Result};
use crate::geom::distortion::Distortion;

impl Frame {
    /// The frame as the pinhole camera of its intrinsics would have taken it: each pixel's ray
    /// is bent by `d` to where the lens put it; colour is read there bilinearly and depth from
    /// the nearest pixel (depth is not blended across an object's edge; z along the optical
    /// axis is the same for both cameras). Pixels whose ray leaves the image get no reading.
    /// Depth registered to the colour image (TUM's) shares its grid, so both are resampled.
    pub fn undistorted(&self, d: &Distortion) -> Result<Frame> {
        d.check_for(&self.intrinsics, self.width, self.height)
            .map_err(|p| Error::bad_file(&self.source, p))?;
        let (w, h) = (self.width, self.height);
        let k = self.intrinsics;
        let mut color = vec![[0u8; 3]; w * h];
        let mut depth = vec![0f32; w * h];
        for v in 0..h {
            for u in 0..w {
                let (x, y) = ((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy);
                let (xd, yd) = d.distort(x, y);
                let (su, sv) = (k.fx * xd + k.cx, k.fy * yd + k.cy);
                // Within the image's pixels (each reaching half a pixel beyond its centre).
                if !(su >= -0.5 && sv >= -0.5 && su < w as f64 - 0.5 && sv < h as f64 - 0.5) {
                    continue;
                }
                let (su, sv) = (su.clamp(0.0, (w - 1) as f64), sv.clamp(0.0, (h - 1) as f64));
                let i = v * w + u;
                let (nu, nv) = (su.round() as usize, sv.round() as usize);
                depth[i] = self.depth[nv * w + nu];
                let (u0, v0) = (
                    (su.floor() as usize).min(w - 2),
                    (sv.floor() as usize).min(h - 2),
                );
                let (fu, fv) = (su - u0 as f64, sv - v0 as f64);
                let at = |uu: usize, vv: usize| self.color[vv * w + uu];
                let (c00, c10, c01, c11) = (
                    at(u0, v0),
                    at(u0 + 1, v0),
                    at(u0, v0 + 1),
                    at(u0 + 1, v0 + 1),
                );
                for c in 0..3 {
                    let top = c00[c] as f64 * (1.0 - fu) + c10[c] as f64 * fu;
                    let bottom = c01[c] as f64 * (1.0 - fu) + c11[c] as f64 * fu;
                    color[i][c] = (top * (1.0 - fv) + bottom * fv).round().clamp(0.0, 255.0) as u8;
                }
            }
        }
        let out = Frame {
            color,
            depth,
            ..self.clone()
        };
        out.validate()?;
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::Intrinsics;

    /// A pattern on the normalised image plane: smooth colour, stepped depth.
    fn pattern(x: f64, y: f64) -> ([u8; 3], f32) {
        let c = |s: f64| ((s.sin() * 0.5 + 0.5) * 255.0).round() as u8;
        (
            [c(6.0 * x), c(5.0 * y + 1.0), c(4.0 * (x + y))],
            if x < 0.1 { 1.5 } else { 2.5 },
        )
    }

    /// The ideal point whose distorted image is `(xd, yd)` (fixed-point inversion).
    fn undistort_point(d: &Distortion, xd: f64, yd: f64) -> (f64, f64) {
        let (mut x, mut y) = (xd, yd);
        for _ in 0..100 {
            let (fx, fy) = d.distort(x, y);
            x += xd - fx;
            y += yd - fy;
        }
        (x, y)
    }

    #[test]
    fn undistorting_a_distorted_picture_gives_the_pinhole_picture() {
        let (mut rng, seed) = crate::rng::Rng::for_test(concat!(module_path!(), ":", line!()));
        let k = Intrinsics {
            fx: rng.range(480.0, 560.0),
            fy: rng.range(480.0, 560.0),
            cx: rng.range(300.0, 340.0),
            cy: rng.range(220.0, 260.0),
        };
        // Lenses like TUM's (which also bends corners back, at k2 -0.95 against k3 1.16),
        // none folding the image over.
        let d = Distortion {
            k1: rng.range(-0.2, 0.3),
            k2: rng.range(-0.1, 0.1),
            p1: rng.range(-0.005, 0.005),
            p2: rng.range(-0.005, 0.005),
            k3: rng.range(-0.05, 0.05),
        };
        let (w, h) = (640, 480);
        // What the lens recorded: each pixel shows the pattern at the ideal point it images.
        let mut frame = Frame {
            width: w,
            height: h,
            intrinsics: k,
            depth: vec![0.0; w * h],
            color: vec![[0; 3]; w * h],
            camera_to_world: None,
            source: "lens.png".into(),
        };
        for v in 0..h {
            for u in 0..w {
                let (x, y) =
                    undistort_point(&d, (u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy);
                let (c, z) = pattern(x, y);
                frame.color[v * w + u] = c;
                frame.depth[v * w + u] = z;
            }
        }
        let out = frame.undistorted(&d).unwrap();
        let (mut color_err, mut depth_wrong, mut inside) = (0.0, 0, 0);
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                if out.depth[i] == 0.0 {
                    continue;
                }
                inside += 1;
                let (c, z) = pattern((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy);
                color_err += (0..3)
                    .map(|j| (out.color[i][j] as f64 - c[j] as f64).abs())
                    .sum::<f64>()
                    / 3.0;
                depth_wrong += (out.depth[i] != z) as usize;
            }
        }
        assert!(inside > w * h * 3 / 4, "seed {seed}: {inside} pixels kept");
        assert!(
            color_err / (inside as f64) < 1.5,
            "seed {seed}: mean colour error {}",
            color_err / inside as f64
        );
        // Only pixels at the depth step may take the other side's depth.
        assert!(
            depth_wrong < 2 * h,
            "seed {seed}: {depth_wrong} depths wrong"
        );
        // Without it, the picture is off by pixels away from the centre.
        let plain = Distortion {
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        };
        let same = frame.undistorted(&plain).unwrap();
        assert!(
            same.color == frame.color,
            "seed {seed}: no distortion changed the colours"
        );
        assert!(
            same.depth == frame.depth,
            "seed {seed}: no distortion changed the depths"
        );
    }

    #[test]
    fn a_lens_that_folds_the_image_is_refused_with_the_file() {
        let frame = Frame {
            width: 64,
            height: 48,
            intrinsics: Intrinsics {
                fx: 50.0,
                fy: 50.0,
                cx: 32.0,
                cy: 24.0,
            },
            depth: vec![1.0; 64 * 48],
            color: vec![[0; 3]; 64 * 48],
            camera_to_world: None,
            source: "d.png".into(),
        };
        let folded = Distortion {
            k1: -3.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        };
        let e = frame.undistorted(&folded).unwrap_err().to_string();
        assert!(e.contains("d.png") && e.contains("fold"), "{e}");
    }
}
