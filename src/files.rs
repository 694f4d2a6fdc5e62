//! File helpers shared by every stage: atomic writes (temp name, then rename, so that nothing
//! written is ever half-written), images in and out, float EXR channels.

use std::path::{Path, PathBuf};

use exr::prelude::{
    AnyChannel, AnyChannels, Encoding, FlatSamples, Image, Layer, LayerAttributes, ReadChannels,
    ReadLayers, SmallVec, WritableImage,
};

use crate::error::{Error, Result};

/// Images wider or taller than this are refused before decoding.
pub const MAX_IMAGE_SIDE: u32 = 16384;
/// ... and so are images smaller than this on either side.
pub const MIN_IMAGE_SIDE: u32 = 16;

/// The temporary sibling of `path` that [`write_atomic`] writes first.
fn temp_sibling(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp{}", std::process::id()))
}

/// Gives `file` the permissions of a newly created file (the umask's), which writers that use
/// their own private temporary files (safetensors: 0600) do not.
fn usual_permissions(file: &Path) -> Result<()> {
    static USUAL: std::sync::OnceLock<Option<std::fs::Permissions>> = std::sync::OnceLock::new();
    let usual = USUAL.get_or_init(|| {
        let probe = file.with_extension("perm-probe");
        let perms = std::fs::File::create(&probe)
            .and_then(|f| f.metadata())
            .map(|m| m.permissions())
            .ok();
        let _ = std::fs::remove_file(&probe);
        perms
    });
    match usual {
        Some(p) => std::fs::set_permissions(file, p.clone()).map_err(|e| Error::io(file, e)),
        None => Ok(()),
    }
}

/// Calls `write` with a temporary path beside `path`, then renames it into place. On any error
/// the temporary file is removed and `path` is untouched.
pub fn write_atomic(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let tmp = temp_sibling(path);
    let result = write(&tmp)
        .and_then(|()| usual_permissions(&tmp))
        .and_then(|()| std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e)));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |tmp| {
        std::fs::write(tmp, bytes).map_err(|e| Error::io(tmp, e))
    })
}

/// Writes an 8-bit RGB image as PNG, atomically.
pub fn write_png_rgb(path: &Path, img: &image::RgbImage) -> Result<()> {
    write_atomic(path, |tmp| {
        img.save_with_format(tmp, image::ImageFormat::Png)
            .map_err(|e| Error::bad_file(path, format!("writing PNG: {e}")))
    })
}

/// Opens an image, checks its dimensions from the header (before allocating), then decodes it.
pub fn read_image(path: &Path) -> Result<image::DynamicImage> {
    let open = || {
        image::ImageReader::open(path)
            .map_err(|e| Error::io(path, e))?
            .with_guessed_format()
            .map_err(|e| Error::io(path, e))
    };
    let (w, h) = open()?
        .into_dimensions()
        .map_err(|e| Error::bad_file(path, format!("not a readable image: {e}")))?;
    check_dimensions(path, w, h)?;
    open()?
        .decode()
        .map_err(|e| Error::bad_file(path, format!("cannot decode image: {e}")))
}

pub fn check_dimensions(path: &Path, w: u32, h: u32) -> Result<()> {
    if !(MIN_IMAGE_SIDE..=MAX_IMAGE_SIDE).contains(&w)
        || !(MIN_IMAGE_SIDE..=MAX_IMAGE_SIDE).contains(&h)
    {
        return Err(Error::bad_file(
            path,
            format!(
                "image is {w}x{h}; relpose accepts sides of {MIN_IMAGE_SIDE} to {MAX_IMAGE_SIDE} pixels"
            ),
        ));
    }
    Ok(())
}

/// The channels of an EXR file's first layer, as f32, with the layer's width and height.
pub struct ExrChannels {
    pub width: usize,
    pub height: usize,
    pub channels: Vec<(String, Vec<f32>)>,
}

impl ExrChannels {
    pub fn get(&self, name: &str) -> Option<&[f32]> {
        self.channels
            .iter()
            .find(|(n, _)| n.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_slice())
    }
}

pub fn read_exr(path: &Path) -> Result<ExrChannels> {
    if !path.exists() {
        return Err(Error::io(path, std::io::ErrorKind::NotFound.into()));
    }
    let image = exr::prelude::read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .non_parallel()
        .from_file(path)
        .map_err(|e| Error::bad_file(path, format!("cannot read EXR: {e}")))?;
    let layer = image.layer_data;
    check_dimensions(path, layer.size.0 as u32, layer.size.1 as u32)?;
    let channels = layer
        .channel_data
        .list
        .into_iter()
        .map(|c| {
            let values = match c.sample_data {
                FlatSamples::F16(v) => v.into_iter().map(|x| x.to_f32()).collect(),
                FlatSamples::F32(v) => v,
                FlatSamples::U32(v) => v.into_iter().map(|x| x as f32).collect(),
            };
            (c.name.to_string(), values)
        })
        .collect();
    Ok(ExrChannels {
        width: layer.size.0,
        height: layer.size.1,
        channels,
    })
}

/// How [`write_exr`] stores samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExrPrecision {
    F32,
    /// Half floats: for data that is half precision already (rendered normals).
    F16,
}

/// Writes float channels (row-major, `width * height` values each) as a ZIP-compressed EXR,
/// atomically.
pub fn write_exr(
    path: &Path,
    width: usize,
    height: usize,
    channels: &[(&str, &[f32])],
    precision: ExrPrecision,
) -> Result<()> {
    for (name, values) in channels {
        if values.len() != width * height {
            return Err(Error::BadInput(format!(
                "EXR channel {name}: {} values for a {width}x{height} image",
                values.len()
            )));
        }
    }
    let list: Vec<AnyChannel<FlatSamples>> = channels
        .iter()
        .map(|(name, values)| {
            let samples = match precision {
                ExrPrecision::F32 => FlatSamples::F32(values.to_vec()),
                ExrPrecision::F16 => {
                    FlatSamples::F16(values.iter().map(|v| half::f16::from_f32(*v)).collect())
                }
            };
            AnyChannel::new(*name, samples)
        })
        .collect();
    let layer = Layer::new(
        (width, height),
        LayerAttributes::default(),
        Encoding::SMALL_LOSSLESS,
        AnyChannels::sort(SmallVec::from_vec(list)),
    );
    write_atomic(path, |tmp| {
        Image::from_layer(layer)
            .write()
            .non_parallel()
            .to_file(tmp)
            .map_err(|e| Error::bad_file(path, format!("writing EXR: {e}")))
    })
}

/// Reads a text file of at most `max_bytes`, refusing anything that is not a regular file (a
/// FIFO would block forever) and checking the size before reading.
pub fn read_text_limited(path: &Path, max_bytes: u64) -> Result<String> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if !meta.is_file() {
        return Err(Error::bad_file(path, "is not a regular file"));
    }
    if meta.len() > max_bytes {
        return Err(Error::bad_file(
            path,
            format!("is {} bytes; at most {max_bytes} expected", meta.len()),
        ));
    }
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    String::from_utf8(bytes).map_err(|_| Error::bad_file(path, "is not UTF-8 text"))
}
