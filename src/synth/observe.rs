//! The observation model: what a depth sensor would have seen of a rendered view. A real
//! frame covers a window of the front face (a Kinect's 57° x 43° is about a quarter of the
//! 90° face), with depth noise that grows with distance, holes at depth edges and elsewhere, a
//! range limit, millimetre steps, and colours off by exposure, white balance, blur and noise.
//! The window is rendered as a pinhole frame from face 1 and then goes through the same
//! resampling and normal estimation as a real frame ([`Scan::from_frame`]), so that training
//! and the synthetic benchmark see what `relpose align` sees on sensor data.

use serde::{Deserialize, Serialize};

use super::View;
use crate::error::Result;
use crate::geom::Intrinsics;
use crate::gpu::Compute;
use crate::rng::Rng;
use crate::scan::{Frame, Scan, face_pixel};

/// Which observation of a view the network and the matcher get.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Observation {
    /// The whole front face, exactly as rendered (the paper's setting).
    #[default]
    Full,
    /// A Kinect-like sensor: a 57° x 43° window with the sensor's noise.
    Kinect,
    /// A drawn sensor: horizontal field of view 50-90°, 4:3 or 16:9, the Kinect's window
    /// often and the clean whole face sometimes (the training mix).
    Sensor,
}

/// One drawn sensor: its window and whether it adds noise.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sensor {
    /// Horizontal field of view, degrees.
    pub horizontal_fov_deg: f64,
    /// Width over height.
    pub aspect: f64,
    /// Image width in pixels (the height follows from the aspect).
    pub width: usize,
    /// Depth beyond this reads as no depth, metres.
    pub max_range: f64,
}

/// The Kinect v1's window (57° x 43°, 4:3) at half its resolution: enough pixels per face
/// pixel at the face sizes relpose runs at.
pub const KINECT: Sensor = Sensor {
    horizontal_fov_deg: 57.0,
    aspect: 4.0 / 3.0,
    width: 320,
    max_range: 4.5,
};

/// Nearest depth a structured-light sensor reads, metres.
const MIN_RANGE: f32 = 0.4;

impl Observation {
    /// The sensor this observation draws, `None` for the exact whole face.
    pub fn draw(self, rng: &mut Rng) -> Option<Sensor> {
        match self {
            Observation::Full => None,
            Observation::Kinect => Some(Sensor {
                max_range: rng.range(4.0, 5.0),
                ..KINECT
            }),
            Observation::Sensor => {
                let pick = rng.f64();
                if pick < 0.2 {
                    None
                } else if pick < 0.55 {
                    Observation::Kinect.draw(rng)
                } else {
                    Some(Sensor {
                        horizontal_fov_deg: rng.range(50.0, 90.0),
                        aspect: if rng.f64() < 0.5 {
                            4.0 / 3.0
                        } else {
                            16.0 / 9.0
                        },
                        width: 320,
                        max_range: rng.range(4.0, 5.0),
                    })
                }
            }
        }
    }

    /// The scan of `view` under this observation. Draws from `rng`; `Full` draws nothing.
    pub fn observe(self, view: &View, rng: &mut Rng, source: std::path::PathBuf) -> Result<Scan> {
        match self.draw(rng) {
            None => Ok(Scan::from_view(view, None, source)),
            Some(sensor) => sensor.observe(view, rng, source),
        }
    }
}

/// The seed of view `view` of room `room`'s observation (FNV-1a of the room's name, mixed with
/// the view's index): every command that observes that view draws the same sensor and noise.
pub(crate) fn view_seed(room: &str, view: usize) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in room.bytes() {
        h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
    }
    (h ^ (view as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)).wrapping_mul(0x0100_0000_01b3)
}

impl Observation {
    /// View `index` of room `room` under this observation, with that view's own seed.
    pub fn observe_view(
        self,
        view: &View,
        room: &str,
        index: usize,
        source: std::path::PathBuf,
    ) -> Result<Scan> {
        self.observe(view, &mut Rng::new(view_seed(room, index)), source)
    }
}

/// sigma(z) of a structured-light sensor's depth (Nguyen et al. 2012), metres.
pub fn depth_sigma(z: f32) -> f32 {
    0.0012 + 0.0019 * (z - 0.4) * (z - 0.4)
}

impl Sensor {
    /// Image height in pixels.
    pub fn height(&self) -> usize {
        ((self.width as f64 / self.aspect).round() as usize).max(1)
    }

    /// The sensor's pinhole intrinsics.
    pub fn intrinsics(&self) -> Intrinsics {
        let (w, h) = (self.width as f64, self.height() as f64);
        let f = 0.5 * w / (0.5 * self.horizontal_fov_deg.to_radians()).tan();
        Intrinsics {
            fx: f,
            fy: f,
            cx: 0.5 * w,
            cy: 0.5 * h,
        }
    }

    /// The scan of `view` through this sensor: its frame, resampled like a real one. An error
    /// names `source` when nothing in the window is within range.
    pub fn observe(&self, view: &View, rng: &mut Rng, source: std::path::PathBuf) -> Result<Scan> {
        Scan::from_frame(&self.frame(view, rng, source), view.size, Compute::Cpu)
    }

    /// The pinhole frame this sensor takes of face 1 of `view`, with noise, holes and colour
    /// changes drawn from `rng`.
    pub fn frame(&self, view: &View, rng: &mut Rng, source: std::path::PathBuf) -> Frame {
        let (w, h) = (self.width, self.height());
        let k = self.intrinsics();
        let mut depth = vec![0f32; w * h];
        let mut color = vec![[0f32; 3]; w * h];
        for v in 0..h {
            for u in 0..w {
                if let Some(p) = face_pixel(&k, u, v, view.size) {
                    depth[v * w + u] = view.depth[p];
                    color[v * w + u] = view.color[p].map(|c| c as f32 / 255.0);
                }
            }
        }
        let depth = self.depth_noise(&depth, w, h, rng);
        let color = color_changes(&color, w, h, rng);
        Frame {
            width: w,
            height: h,
            intrinsics: k,
            depth,
            color,
            camera_to_world: None,
            source,
        }
    }

    /// Holes at depth edges, random holes, range limits, distance-dependent noise, 1 mm steps.
    fn depth_noise(&self, clean: &[f32], w: usize, h: usize, rng: &mut Rng) -> Vec<f32> {
        let mut out = clean.to_vec();
        // Structured light loses the pattern where depth jumps: drop most edge pixels.
        for v in 0..h {
            for u in 0..w {
                let z = clean[v * w + u];
                if z <= 0.0 {
                    continue;
                }
                let jump = [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)]
                    .iter()
                    .any(|(du, dv)| {
                        let (x, y) = (u as i64 + du, v as i64 + dv);
                        if x < 0 || y < 0 || x >= w as i64 || y >= h as i64 {
                            return false;
                        }
                        let n = clean[y as usize * w + x as usize];
                        n <= 0.0 || (n - z).abs() > 0.03 + 0.03 * z
                    });
                if jump && rng.f64() < 0.7 {
                    out[v * w + u] = 0.0;
                }
            }
        }
        // A few blobs (dark or shiny surfaces) and scattered pixels read nothing.
        for _ in 0..rng.below(5) {
            let (cu, cv) = (rng.range(0.0, w as f64), rng.range(0.0, h as f64));
            let r = rng.range(0.02, 0.08) * w as f64;
            for v in 0..h {
                for u in 0..w {
                    let (du, dv) = (u as f64 - cu, v as f64 - cv);
                    if du * du + dv * dv < r * r {
                        out[v * w + u] = 0.0;
                    }
                }
            }
        }
        let scattered = rng.range(0.0, 0.02);
        for z in out.iter_mut() {
            if *z <= 0.0 {
                continue;
            }
            if rng.f64() < scattered || *z < MIN_RANGE || *z as f64 > self.max_range {
                *z = 0.0;
                continue;
            }
            let noisy = *z + depth_sigma(*z) * rng.normal() as f32;
            *z = ((noisy * 1000.0).round() / 1000.0).max(0.0);
        }
        out
    }
}

/// Exposure, white balance, a blur now and then, and sensor noise, quantised to 8 bits.
fn color_changes(clean: &[[f32; 3]], w: usize, h: usize, rng: &mut Rng) -> Vec<[u8; 3]> {
    let gain = rng.range(0.6, 1.4) as f32;
    let balance = [0, 1, 2].map(|_| rng.range(0.85, 1.15) as f32);
    let sigma = rng.range(0.0, 0.03);
    let blurred = if rng.f64() < 0.5 {
        box_blur(clean, w, h)
    } else {
        clean.to_vec()
    };
    blurred
        .iter()
        .map(|c| {
            crate::scan::rgb8(
                [0, 1, 2].map(|k| c[k] * gain * balance[k] + (sigma * rng.normal()) as f32),
            )
        })
        .collect()
}

/// A 3x3 box blur, clamped at the borders.
fn box_blur(src: &[[f32; 3]], w: usize, h: usize) -> Vec<[f32; 3]> {
    let mut out = vec![[0f32; 3]; src.len()];
    for v in 0..h {
        for u in 0..w {
            let mut sum = [0f32; 3];
            for dv in -1i64..=1 {
                for du in -1i64..=1 {
                    let x = (u as i64 + du).clamp(0, w as i64 - 1) as usize;
                    let y = (v as i64 + dv).clamp(0, h as i64 - 1) as usize;
                    for k in 0..3 {
                        sum[k] += src[y * w + x][k];
                    }
                }
            }
            out[v * w + u] = sum.map(|x| x / 9.0);
        }
    }
    out
}
