//! Lens distortion in OpenCV's five-coefficient model (`k1, k2, p1, p2, k3`): a camera that
//! is not a pinhole (TUM freiburg1's colour camera, whose images come uncorrected) bends the
//! rays of a normalised image point `(x, y)` to
//! `x' = x (1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2 x²)` and
//! `y' = y (1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2 y²) + 2 p2 x y`, `r² = x² + y²`.

use serde::{Deserialize, Serialize};

use super::Intrinsics;

/// OpenCV's radial (`k1`, `k2`, `k3`) and tangential (`p1`, `p2`) coefficients.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Distortion {
    /// Radial, r².
    pub k1: f64,
    /// Radial, r⁴.
    pub k2: f64,
    /// Tangential.
    pub p1: f64,
    /// Tangential.
    pub p2: f64,
    /// Radial, r⁶.
    pub k3: f64,
}

/// Coefficients beyond this size describe no lens (OpenCV's calibrations of wide lenses stay
/// within a few units).
const MAX_COEFFICIENT: f64 = 100.0;

/// The coefficients' names in the order they are written.
pub const NAMES: [&str; 5] = ["k1", "k2", "p1", "p2", "k3"];

impl Distortion {
    /// Reads `k1:k2:p1:p2:k3`; the error names the coefficient that is wrong.
    pub fn parse(text: &str) -> Result<Distortion, String> {
        let parts: Vec<&str> = text.split(':').collect();
        if parts.len() != 5 {
            return Err(format!(
                "distortion `{text}`: expected five coefficients k1:k2:p1:p2:k3 (OpenCV's order), \
                 got {}",
                parts.len()
            ));
        }
        let mut v = [0.0; 5];
        for (k, (part, name)) in parts.iter().zip(NAMES).enumerate() {
            v[k] = part.trim().parse::<f64>().map_err(|_| {
                format!(
                    "distortion `{text}`: {name} `{}` is not a number",
                    part.trim()
                )
            })?;
        }
        let d = Distortion {
            k1: v[0],
            k2: v[1],
            p1: v[2],
            p2: v[3],
            k3: v[4],
        };
        d.check().map_err(|p| format!("distortion `{text}`: {p}"))?;
        Ok(d)
    }

    fn values(&self) -> [f64; 5] {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
    }

    /// The problem with the coefficients alone, naming the coefficient.
    pub fn check(&self) -> Result<(), String> {
        for (name, v) in NAMES.iter().zip(self.values()) {
            if !v.is_finite() {
                return Err(format!("{name} is {v}, not a finite number"));
            }
            if v.abs() > MAX_COEFFICIENT {
                return Err(format!(
                    "{name} is {v}; coefficients of a lens are within ±{MAX_COEFFICIENT}"
                ));
            }
        }
        Ok(())
    }

    /// The problem with using them on a `width x height` image with intrinsics `k`: the model
    /// must not fold over inside the image (the distorted radius must grow with the radius out
    /// to the farthest corner, and stay positive), else undistortion has no single answer.
    pub fn check_for(&self, k: &Intrinsics, width: usize, height: usize) -> Result<(), String> {
        self.check()?;
        let corner = [
            (0.0, 0.0),
            (width as f64, 0.0),
            (0.0, height as f64),
            (width as f64, height as f64),
        ]
        .iter()
        .map(|(u, v)| (((u - k.cx) / k.fx).powi(2) + ((v - k.cy) / k.fy).powi(2)).sqrt())
        .fold(0.0, f64::max);
        const STEPS: usize = 200;
        let radial = |r: f64| {
            let r2 = r * r;
            r * (1.0 + self.k1 * r2 + self.k2 * r2 * r2 + self.k3 * r2 * r2 * r2)
        };
        let mut last = 0.0;
        for s in 1..=STEPS {
            let r = corner * s as f64 / STEPS as f64;
            let d = radial(r);
            if d <= last {
                return Err(format!(
                    "k1, k2, k3 ({}, {}, {}) fold the image over at {:.0}% of the way to its \
                     corner: no lens does that; are they in OpenCV's order k1:k2:p1:p2:k3?",
                    self.k1,
                    self.k2,
                    self.k3,
                    100.0 * s as f64 / STEPS as f64
                ));
            }
            last = d;
        }
        Ok(())
    }

    /// Where the lens puts the normalised point `(x, y)` of the ideal pinhole.
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2 + self.k3 * r2 * r2 * r2;
        (
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// `k1:k2:p1:p2:k3`, as [`Distortion::parse`] reads it.
    pub fn spec(&self) -> String {
        self.values()
            .iter()
            .map(|v| v.to_string())
            .collect::<Vec<_>>()
            .join(":")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// TUM's published calibration of freiburg1's colour camera.
    pub(crate) const FREIBURG1: Distortion = Distortion {
        k1: 0.2624,
        k2: -0.9531,
        p1: -0.0054,
        p2: 0.0026,
        k3: 1.1633,
    };

    #[test]
    fn coefficients_read_back_and_bad_ones_are_named() {
        let d = Distortion::parse("0.2624:-0.9531:-0.0054:0.0026:1.1633").unwrap();
        assert_eq!(d, FREIBURG1);
        assert_eq!(Distortion::parse(&d.spec()).unwrap(), d);
        let e = Distortion::parse("0.1:x:0:0:0").unwrap_err();
        assert!(e.contains("k2 `x` is not a number"), "{e}");
        let e = Distortion::parse("0.1:0:0:0").unwrap_err();
        assert!(e.contains("five coefficients"), "{e}");
        let e = Distortion::parse("0:0:NaN:0:0").unwrap_err();
        assert!(e.contains("p1 is NaN"), "{e}");
        let e = Distortion::parse("0:0:0:0:1e9").unwrap_err();
        assert!(e.contains("k3 is 1000000000"), "{e}");
        // TUM's lens is fine on its own images; a strongly negative k1 folds them over.
        let k = Intrinsics {
            fx: 517.3,
            fy: 516.5,
            cx: 318.6,
            cy: 255.3,
        };
        assert!(FREIBURG1.check_for(&k, 640, 480).is_ok());
        let folded = Distortion {
            k1: -2.0,
            ..FREIBURG1
        };
        let e = folded.check_for(&k, 640, 480).unwrap_err();
        assert!(e.contains("fold"), "{e}");
    }

    #[test]
    fn no_coefficients_leave_points_alone() {
        let none = Distortion {
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        };
        let (mut rng, seed) = crate::rng::Rng::for_test(concat!(module_path!(), ":", line!()));
        for _ in 0..100 {
            let (x, y) = (rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
            assert_eq!(none.distort(x, y), (x, y), "seed {seed}");
            // Radial distortion keeps the direction from the centre.
            let radial = Distortion {
                p1: 0.0,
                p2: 0.0,
                ..FREIBURG1
            };
            let (u, v) = radial.distort(x, y);
            assert!((u * y - v * x).abs() < 1e-12, "seed {seed}");
        }
    }
}
