//! `relpose._relpose`: the crate's one entry point ([`relpose::Aligner`]) bound for Python.
//! Frames come in as numpy arrays (checked here again, whatever the Python layer checked) or
//! as the scan names the command line takes; answers go out as numpy arrays and the same JSON
//! that `relpose align --json` writes. The GIL is released while a pair is aligned.

use std::path::{Path, PathBuf};

use numpy::ndarray::Array2;
use numpy::{PyArray2, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::exceptions::{
    PyBlockingIOError, PyFileNotFoundError, PyOSError, PyRuntimeError, PyValueError,
};
use pyo3::prelude::*;
use relpose::pipeline::AlignerBuilder;
use relpose::pipeline::build::DeviceChoice;
use relpose::pipeline::spec::{Loaded, ScanSpec};

/// A relpose error as the Python exception a caller expects: a missing file is
/// `FileNotFoundError`, a results file another run holds `BlockingIOError`, other I/O
/// `OSError`, bad input `ValueError`, the rest `RuntimeError`.
fn py_err(e: relpose::Error) -> PyErr {
    use relpose::Error;
    let text = e.to_string();
    match &e {
        Error::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(text)
        }
        Error::Io { source, .. } if source.kind() == std::io::ErrorKind::WouldBlock => {
            PyBlockingIOError::new_err(text)
        }
        Error::Io { .. } => PyOSError::new_err(text),
        Error::BadFile { .. } | Error::BadInput(_) | Error::Degenerate(_) => {
            PyValueError::new_err(text)
        }
        _ => PyRuntimeError::new_err(text),
    }
}

fn value_error(text: String) -> PyErr {
    PyValueError::new_err(text)
}

/// A 4x4 float64 numpy array of a pose (the README's convention: p_B = R p_A + t).
fn pose_array<'py>(py: Python<'py>, pose: &relpose::Pose) -> Bound<'py, PyArray2<f64>> {
    let m = pose.to_matrix4();
    let flat: Vec<f64> = m.iter().flatten().copied().collect();
    PyArray2::from_owned_array(
        py,
        Array2::from_shape_vec((4, 4), flat).expect("16 values make a 4x4"),
    )
}

/// A probability as Python prints one (`None` where the model has no calibration).
fn probability_text(p: Option<f64>) -> String {
    p.map_or("None".into(), |p| format!("{p:.3}"))
}

/// What a frame is: one read or assembled at full resolution, or a synthetic dataset's view
/// (made into a scan at the aligner's face size when aligned).
enum Source {
    Real(relpose::scan::Frame),
    Synthetic(ScanSpec),
}

/// One RGB-D frame to align.
#[pyclass(frozen, module = "relpose._relpose")]
struct Frame {
    source: Source,
    /// The frame as the caller named it (the scan name, or `name=`), for `to_dict()`'s `a`, `b`.
    name: String,
}

/// Checks that `k` is a pinhole camera matrix: `[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`, finite,
/// with the skew `s` at most 0.001 fx (relpose's cameras have none).
fn intrinsics_of(k: &numpy::ndarray::ArrayView2<f64>) -> PyResult<relpose::geom::Intrinsics> {
    if k.shape() != [3, 3] {
        return Err(value_error(format!(
            "K: expected a 3x3 camera matrix, got shape {:?}",
            k.shape()
        )));
    }
    if k.iter().any(|v| !v.is_finite()) {
        return Err(value_error("K: has NaN or infinite entries".into()));
    }
    let row2 = [k[[2, 0]], k[[2, 1]], k[[2, 2]]];
    if row2 != [0.0, 0.0, 1.0] || k[[1, 0]] != 0.0 || k[[0, 1]].abs() > 1e-3 * k[[0, 0]].abs() {
        return Err(value_error(format!(
            "K: {k:?} is not a camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]"
        )));
    }
    Ok(relpose::geom::Intrinsics {
        fx: k[[0, 0]],
        fy: k[[1, 1]],
        cx: k[[0, 2]],
        cy: k[[1, 2]],
    })
}

#[pymethods]
impl Frame {
    /// A frame from arrays: colour HxWx3 uint8, depth HxW float32 in metres (0 = no reading),
    /// K the 3x3 camera matrix, dist OpenCV's five distortion coefficients (k1, k2, p1, p2, k3)
    /// of the colour camera, undone here.
    #[new]
    #[pyo3(signature = (color, depth, k, dist=None, name=None))]
    fn new(
        color: PyReadonlyArray3<'_, u8>,
        depth: PyReadonlyArray2<'_, f32>,
        k: PyReadonlyArray2<'_, f64>,
        dist: Option<[f64; 5]>,
        name: Option<String>,
    ) -> PyResult<Frame> {
        let (color, depth, k) = (color.as_array(), depth.as_array(), k.as_array());
        let intrinsics = intrinsics_of(&k)?;
        let [h, w, channels] = [color.shape()[0], color.shape()[1], color.shape()[2]];
        if channels != 3 {
            return Err(value_error(format!(
                "color: expected 3 channels (HxWx3, RGB), got {channels}"
            )));
        }
        if depth.shape() != [h, w] {
            return Err(value_error(format!(
                "color is {w}x{h} but depth is {}x{}: both must be registered to one grid",
                depth.shape()[1],
                depth.shape()[0]
            )));
        }
        let side = |v: usize| u32::try_from(v).unwrap_or(u32::MAX);
        relpose::files::check_dimensions(Path::new("color"), side(w), side(h)).map_err(py_err)?;
        let frame = relpose::scan::Frame {
            width: w,
            height: h,
            intrinsics,
            depth: depth.iter().copied().collect(),
            color: color
                .rows()
                .into_iter()
                .map(|c| [c[0], c[1], c[2]])
                .collect(),
            camera_to_world: None,
            source: PathBuf::from(name.as_deref().unwrap_or("frame from arrays")),
        };
        if let Some(i) = frame.depth.iter().position(|d| !d.is_finite()) {
            return Err(value_error(format!(
                "depth: pixel ({}, {}) is {} (NaN or infinite); 0 means no reading",
                i % w,
                i / w,
                frame.depth[i]
            )));
        }
        frame.validate().map_err(py_err)?;
        let frame = match dist {
            Some([k1, k2, p1, p2, k3]) => frame
                .undistorted(&relpose::geom::distortion::Distortion { k1, k2, p1, p2, k3 })
                .map_err(py_err)?,
            None => frame,
        };
        Ok(Frame {
            name: frame.source.display().to_string(),
            source: Source::Real(frame),
        })
    }

    /// A frame named as the command line names scans: `DIR/frame-000010`,
    /// `tum=DIR,index=N[,intrinsics=fx:fy:cx:cy][,dist=...]`,
    /// `color=C.png,depth=D.png,intrinsics=fx:fy:cx:cy[,scale=1000]`, or a synthetic view
    /// `DATA/room_00012/view_03`; relative paths from `base` (default: the current folder).
    #[staticmethod]
    #[pyo3(signature = (spec, base=None))]
    fn load(py: Python<'_>, spec: &str, base: Option<PathBuf>) -> PyResult<Frame> {
        let base = base.unwrap_or_default();
        let parsed = ScanSpec::parse(spec, &base).map_err(py_err)?;
        let source = match parsed {
            ScanSpec::Frame(f) => Source::Real(py.detach(|| f.load()).map_err(py_err)?),
            synthetic => Source::Synthetic(synthetic),
        };
        Ok(Frame {
            source,
            name: spec.to_string(),
        })
    }

    /// Pixels across (None for a synthetic view).
    #[getter]
    fn width(&self) -> Option<usize> {
        match &self.source {
            Source::Real(f) => Some(f.width),
            Source::Synthetic(_) => None,
        }
    }

    /// Pixels down (None for a synthetic view).
    #[getter]
    fn height(&self) -> Option<usize> {
        match &self.source {
            Source::Real(f) => Some(f.height),
            Source::Synthetic(_) => None,
        }
    }

    /// The colour, HxWx3 uint8 RGB (None for a synthetic view).
    #[getter]
    fn color<'py>(&self, py: Python<'py>) -> Option<Bound<'py, numpy::PyArray3<u8>>> {
        let Source::Real(f) = &self.source else {
            return None;
        };
        let flat: Vec<u8> = f.color.iter().flatten().copied().collect();
        numpy::ndarray::Array3::from_shape_vec((f.height, f.width, 3), flat)
            .ok()
            .map(|a| numpy::PyArray3::from_owned_array(py, a))
    }

    /// The depth, HxW float32 metres, 0 where there is no reading (None for a synthetic view).
    #[getter]
    fn depth<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f32>>> {
        let Source::Real(f) = &self.source else {
            return None;
        };
        Array2::from_shape_vec((f.height, f.width), f.depth.clone())
            .ok()
            .map(|a| PyArray2::from_owned_array(py, a))
    }

    /// The 3x3 camera matrix (None for a synthetic view).
    #[getter]
    #[allow(non_snake_case)]
    fn K<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f64>>> {
        let Source::Real(f) = &self.source else {
            return None;
        };
        let k = &f.intrinsics;
        let m = vec![k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0];
        Array2::from_shape_vec((3, 3), m)
            .ok()
            .map(|a| PyArray2::from_owned_array(py, a))
    }

    /// The camera-to-world pose the source gives (a 7-Scenes pose file, TUM's ground truth),
    /// as a 4x4 float64 array, or None.
    #[getter]
    fn camera_to_world<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f64>>> {
        match &self.source {
            Source::Real(f) => f.camera_to_world.as_ref().map(|p| pose_array(py, p)),
            Source::Synthetic(_) => None,
        }
    }

    fn __repr__(&self) -> String {
        match &self.source {
            Source::Real(f) => format!("Frame({}x{}, {})", f.width, f.height, f.source.display()),
            Source::Synthetic(s) => format!("Frame({s:?})"),
        }
    }
}

/// One of the best distinct hypotheses: its pose, where it came from, its confidence and
/// calibrated probability.
#[pyclass(frozen, module = "relpose._relpose")]
struct Hypothesis {
    pose: relpose::Pose,
    #[pyo3(get)]
    source: String,
    #[pyo3(get)]
    confidence: f64,
    #[pyo3(get)]
    probability: Option<f64>,
}

#[pymethods]
impl Hypothesis {
    /// The pose A→B, 4x4 float64.
    #[getter]
    fn pose<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        pose_array(py, &self.pose)
    }

    fn __repr__(&self) -> String {
        format!(
            "Hypothesis(source={:?}, confidence={:.3}, probability={})",
            self.source,
            self.confidence,
            probability_text(self.probability)
        )
    }
}

/// What aligning a pair gave; `to_dict()` is the JSON `relpose align --json` writes.
#[pyclass(frozen, module = "relpose._relpose")]
struct Alignment {
    pose: relpose::Pose,
    #[pyo3(get)]
    confidence: f64,
    #[pyo3(get)]
    probability: Option<f64>,
    /// Whether no hypothesis was probably right, so the pose is the identity.
    #[pyo3(get)]
    fallback: bool,
    hypotheses: Vec<relpose::pipeline::Hypothesis>,
    /// `align --json`'s text.
    json: String,
}

impl Alignment {
    /// The answer with `align --json`'s text: the frames' names and, where both carry a pose,
    /// the ground truth and the errors against it.
    fn of(
        r: &relpose::pipeline::Alignment,
        names: [&str; 2],
        truth: Option<&relpose::pipeline::report::TruthErrors>,
    ) -> PyResult<Alignment> {
        let value = relpose::pipeline::report::alignment_json(r, names, truth);
        Ok(Alignment {
            pose: r.pose,
            confidence: r.confidence,
            probability: r.probability,
            fallback: r.fallback,
            hypotheses: r.hypotheses.clone(),
            json: serde_json::to_string(&value)
                .map_err(|e| PyRuntimeError::new_err(e.to_string()))?,
        })
    }

    /// One key of the JSON as a Python object.
    fn key<'py>(&self, py: Python<'py>, key: &str) -> PyResult<Bound<'py, PyAny>> {
        let d = self.to_dict(py)?;
        d.get_item(key)
    }
}

#[pymethods]
impl Alignment {
    /// The pose mapping A's camera frame into B's (p_B = R p_A + t), 4x4 float64.
    #[getter]
    fn pose<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        pose_array(py, &self.pose)
    }

    /// The best distinct hypotheses, the answer first (unless it fell back to the identity).
    #[getter]
    fn hypotheses(&self) -> Vec<Hypothesis> {
        self.hypotheses
            .iter()
            .map(|h| Hypothesis {
                pose: h.pose,
                source: h.source.clone(),
                confidence: h.confidence,
                probability: h.probability,
            })
            .collect()
    }

    /// Each recurrent step's answer (as in `align --json`).
    #[getter]
    fn steps<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.key(py, "steps")
    }

    /// Seconds per stage and in all (as in `align --json`).
    #[getter]
    fn timings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.key(py, "timings")
    }

    /// Everything, as the JSON `relpose align --json` writes (a dict).
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        py.import("json")?
            .call_method1("loads", (self.json.as_str(),))
    }

    fn __repr__(&self) -> String {
        format!(
            "Alignment(confidence={:.3}, probability={})",
            self.confidence,
            probability_text(self.probability)
        )
    }
}

/// The shipped models (or given weights and parameters), loaded once; aligning releases the
/// GIL, so threads align pairs in parallel.
#[pyclass(frozen, module = "relpose._relpose")]
struct Aligner {
    aligner: relpose::Aligner,
    options_hash: String,
}

#[pymethods]
impl Aligner {
    /// `device`: "auto" (the GPU if one opens; on a CPU adapter such as lavapipe the network
    /// runs on candle), "gpu" or "cpu". `weights`: a safetensors file from `relpose train`,
    /// `params`: pipeline parameters (JSON); either aligns every pair with one model.
    /// `fallback`: the identity where no hypothesis is probably right (`align --fallback`).
    #[new]
    #[pyo3(signature = (device="auto", weights=None, params=None, fallback=false))]
    fn new(
        py: Python<'_>,
        device: &str,
        weights: Option<PathBuf>,
        params: Option<PathBuf>,
        fallback: bool,
    ) -> PyResult<Aligner> {
        let device = match device {
            "auto" => DeviceChoice::Auto,
            "gpu" => DeviceChoice::Gpu,
            "cpu" => DeviceChoice::Cpu,
            other => {
                return Err(value_error(format!(
                    "device: {other:?}; expected \"auto\", \"gpu\" or \"cpu\""
                )));
            }
        };
        let mut builder = AlignerBuilder {
            weights,
            params,
            device,
            ..AlignerBuilder::default()
        };
        builder.options.fallback = fallback;
        py.detach(|| {
            let gpu = match device {
                DeviceChoice::Cpu => None,
                DeviceChoice::Gpu => Some(relpose::Gpu::new()?),
                DeviceChoice::Auto => relpose::Gpu::new().ok(),
            };
            Ok(Aligner {
                aligner: builder.build(gpu.as_ref())?,
                options_hash: builder.options_hash()?,
            })
        })
        .map_err(py_err)
    }

    /// Aligns `a` with `b`: the pose that maps A's camera frame into B's, with its confidence,
    /// probability and hypotheses.
    fn align(&self, py: Python<'_>, a: &Frame, b: &Frame) -> PyResult<Alignment> {
        let r = py
            .detach(|| {
                let load = |f: &Frame| -> relpose::Result<Loaded> {
                    match &f.source {
                        Source::Real(frame) => Ok(Loaded {
                            scan: relpose::Scan::from_frame(
                                frame,
                                self.aligner.face_size(),
                                self.aligner.compute(),
                            )?,
                            frame: Some(frame.clone()),
                        }),
                        Source::Synthetic(spec) => {
                            spec.load(self.aligner.face_size(), self.aligner.compute())
                        }
                    }
                };
                let (la, lb) = rayon_join(|| load(a), || load(b));
                let (la, lb) = (la?, lb?);
                let r = self.aligner.align_loaded(&la, &lb)?;
                let truth = relpose::pipeline::report::TruthErrors::of(&r.pose, &la.scan, &lb.scan);
                Ok((r, truth))
            })
            .map_err(py_err)?;
        Alignment::of(&r.0, [&a.name, &b.name], r.1.as_ref())
    }

    /// The results line `relpose batch` writes for one line of a pair list (JSON text): the
    /// pair named relative to `base` (the list's folder) and aligned, or the error of a line
    /// that does not parse or a pair that fails; never raises for a bad pair.
    #[pyo3(signature = (text, base, line=1, list="pairs.jsonl"))]
    fn align_line(
        &self,
        py: Python<'_>,
        text: &str,
        base: PathBuf,
        line: usize,
        list: &str,
    ) -> PyResult<String> {
        let (value, _) = py.detach(|| {
            relpose::pipeline::batch::result_line(
                text.trim(),
                line,
                Path::new(list),
                &self.options_hash,
                |p| self.aligner.align_pair(p, &base, false),
            )
        });
        serde_json::to_string(&value).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// The models and where they run, in words.
    fn describe(&self) -> String {
        self.aligner.describe()
    }

    /// What `relpose batch` records of the models and options (`"options_hash"`): a rerun
    /// skips the pairs finished with the same.
    #[getter]
    fn options_hash(&self) -> String {
        self.options_hash.clone()
    }

    fn __repr__(&self) -> String {
        format!("Aligner({})", self.aligner.describe())
    }
}

/// A results file written as `relpose batch` writes one (its lock, its resume, whole lines
/// only), for runs that align a pair list elsewhere (a Ray cluster) and write here.
#[pyclass(module = "relpose._relpose")]
struct ResultsFile {
    /// `None` once closed (the lock released).
    file: Option<relpose::pipeline::batch::ResultsFile>,
    path: PathBuf,
}

impl ResultsFile {
    fn open_file(&mut self) -> PyResult<&mut relpose::pipeline::batch::ResultsFile> {
        self.file.as_mut().ok_or_else(|| {
            value_error(format!(
                "{}: the results file is closed",
                self.path.display()
            ))
        })
    }
}

#[pymethods]
impl ResultsFile {
    /// Opens `path` for appending (created if missing) and locks it for this run alone; the
    /// results already in it are read under `options_hash` (a torn last line cut off).
    #[new]
    fn new(py: Python<'_>, path: PathBuf, options_hash: &str) -> PyResult<ResultsFile> {
        let file = py
            .detach(|| relpose::pipeline::batch::ResultsFile::open(&path, options_hash))
            .map_err(py_err)?;
        Ok(ResultsFile {
            file: Some(file),
            path,
        })
    }

    /// Whether the pair list's line `text` was finished before with these options (each
    /// earlier answer counts once, as in `relpose batch`).
    fn finished(&mut self, text: &str) -> PyResult<bool> {
        Ok(self.open_file()?.take_finished(text))
    }

    /// Appends one results line (JSON text of an object, as `Aligner.align_line` returns it)
    /// in a single write.
    fn append(&mut self, line: &str) -> PyResult<()> {
        let value: serde_json::Value = match serde_json::from_str(line) {
            Ok(v @ serde_json::Value::Object(_)) => v,
            _ => return Err(value_error(format!("not a results line: {line:.80}"))),
        };
        self.open_file()?.append(&value).map_err(py_err)
    }

    /// Whether opening cut off a torn last line (a run stopped while writing it).
    #[getter]
    fn torn(&self) -> bool {
        self.file.as_ref().is_some_and(|f| f.torn())
    }

    /// Closes the file, releasing its lock (also at the end of a `with` block).
    fn close(&mut self) {
        self.file = None;
    }

    fn __enter__(slf: Py<Self>) -> Py<Self> {
        slf
    }

    #[pyo3(signature = (*_args))]
    fn __exit__(&mut self, _args: &Bound<'_, pyo3::types::PyTuple>) {
        self.close();
    }

    fn __repr__(&self) -> String {
        let state = if self.file.is_some() {
            "open"
        } else {
            "closed"
        };
        format!(
            "ResultsFile({:?}, {state})",
            self.path.display().to_string()
        )
    }
}

/// Both closures side by side on rayon's pool (decoding and resampling are mostly one
/// thread's work each).
fn rayon_join<A: Send, B: Send>(
    a: impl FnOnce() -> A + Send,
    b: impl FnOnce() -> B + Send,
) -> (A, B) {
    rayon::join(a, b)
}

/// What `relpose batch` records of a pair list's line (`"input_hash"`): the hash of its text,
/// trimmed.
#[pyfunction]
fn line_hash(text: &str) -> String {
    relpose::pipeline::batch::stable_hash(&[text.trim().as_bytes()])
}

#[pymodule]
fn _relpose(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(line_hash, m)?)?;
    m.add_class::<Aligner>()?;
    m.add_class::<Frame>()?;
    m.add_class::<Alignment>()?;
    m.add_class::<Hypothesis>()?;
    m.add_class::<ResultsFile>()?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
