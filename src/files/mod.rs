//! File helpers shared by every stage: atomic writes (temp name, then rename, so that nothing
//! written is ever half-written), images in and out, float EXR channels.

mod guard;

pub use guard::{FRAME_FILES, Guard, Input};

use std::path::{Path, PathBuf};

use exr::prelude::{
    AnyChannel, AnyChannels, Encoding, FlatSamples, Image, Layer, LayerAttributes, ReadChannels,
    ReadLayers, SmallVec, WritableImage,
};

use crate::error::{Error, Result};

use crate::limits::{MAX_IMAGE_FILE_BYTES, MAX_IMAGE_PIXELS};
pub use crate::limits::{MAX_IMAGE_SIDE, MIN_IMAGE_SIDE};

/// An unpredictable number for a temporary file's name: std's per-process random hash keys
/// over the time and a counter.
fn unpredictable() -> u64 {
    use std::hash::{BuildHasher, Hasher};
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u64(COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed));
    h.write_u128(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0),
    );
    h.write_u32(std::process::id());
    h.finish()
}

/// Where a write to `path` lands: through a symlink to its target (as the user asked, the link
/// stays), else `path` itself.
pub fn write_target(path: &Path) -> Result<PathBuf> {
    let mut at = path.to_path_buf();
    for _ in 0..40 {
        match std::fs::symlink_metadata(&at) {
            Ok(m) if m.file_type().is_symlink() => {
                let to = std::fs::read_link(&at).map_err(|e| Error::io(&at, e))?;
                at = match at.parent() {
                    Some(dir) if to.is_relative() => dir.join(to),
                    _ => to,
                };
            }
            _ => return Ok(at),
        }
    }
    Err(Error::bad_file(
        path,
        "is a chain of more than 40 symlinks (a loop?)",
    ))
}

/// Creates a new temporary file beside `target`: exclusively (an existing file or a planted
/// symlink under the name is never opened), not following a symlink, under an unpredictable
/// name, with the permissions of the file it will replace (or the umask's for a new one).
fn create_temp_beside(target: &Path) -> Result<(PathBuf, std::fs::File)> {
    use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mode = std::fs::metadata(target)
        .map(|m| m.permissions().mode() & 0o777)
        .unwrap_or(0o666);
    let mut last = None;
    for _ in 0..8 {
        let tmp = target.with_file_name(format!(".{name}.{:016x}.tmp", unpredictable()));
        match std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(mode)
            .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
            .open(&tmp)
        {
            Ok(file) => {
                // The mode given at creation is cut by the umask; a replaced file keeps its own.
                if mode != 0o666 {
                    let _ = file.set_permissions(std::fs::Permissions::from_mode(mode));
                }
                return Ok((tmp, file));
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => last = Some(e),
            Err(e) => return Err(Error::io(target, e)),
        }
    }
    Err(Error::io(
        target,
        last.unwrap_or_else(|| std::io::Error::other("no free temporary name")),
    ))
}

/// Makes the output folder `dir` (and its parents); a file in its place is named as such.
pub(crate) fn create_out_dir(dir: &Path) -> Result<()> {
    if std::fs::metadata(dir).is_ok_and(|m| !m.is_dir()) {
        return Err(Error::bad_file(
            dir,
            "exists and is not a folder; the output here is a folder",
        ));
    }
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))
}

/// Refuses an output path that holds something other than a regular file: the atomic rename
/// would replace whatever is there, a FIFO or a device node included. Commands call it before
/// their work, `write_atomic` again before writing.
pub fn check_out(path: &Path) -> Result<()> {
    match std::fs::metadata(path) {
        Ok(meta) if !meta.is_file() => Err(Error::bad_file(
            path,
            "exists and is not a regular file; relpose only replaces regular files",
        )),
        _ => Ok(()),
    }
}

/// Calls `write` with a new temporary file beside `path` ([`create_temp_beside`]), then renames
/// it into place; a symlink at `path` is written through to its target. On any error the
/// temporary file is removed and `path` is untouched.
pub(crate) fn write_atomic(
    path: &Path,
    write: impl FnOnce(&mut std::fs::File) -> Result<()>,
) -> Result<()> {
    check_out(path)?;
    let target = write_target(path)?;
    if let Some(dir) = target.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let (tmp, mut file) = create_temp_beside(&target)?;
    let result = write(&mut file)
        .and_then(|()| std::fs::rename(&tmp, &target).map_err(|e| Error::io(path, e)));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Writes `bytes` to `path` atomically (a temporary file, then a rename).
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    write_atomic(path, |file| {
        file.write_all(bytes).map_err(|e| Error::io(path, e))
    })
}

/// Writes an image as PNG to `path` atomically (encoded in memory first).
pub(crate) fn write_png<P>(path: &Path, img: &image::ImageBuffer<P, Vec<P::Subpixel>>) -> Result<()>
where
    P: image::Pixel + image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
{
    let mut bytes = std::io::Cursor::new(Vec::new());
    img.write_to(&mut bytes, image::ImageFormat::Png)
        .map_err(|e| Error::bad_file(path, format!("writing PNG: {e}")))?;
    write_bytes_atomic(path, bytes.get_ref())
}

/// Writes named tensors as safetensors to `path` atomically (serialised in memory first).
pub(crate) fn write_safetensors(
    path: &Path,
    tensors: &std::collections::HashMap<String, candle_core::Tensor>,
) -> Result<()> {
    let bytes = safetensors::serialize(tensors.iter(), None)
        .map_err(|e| Error::bad_file(path, format!("writing safetensors: {e}")))?;
    write_bytes_atomic(path, &bytes)
}

/// A coloured point cloud as binary little-endian PLY (x, y, z float; red, green, blue
/// uchar), written atomically; `comment` goes into the header.
pub fn write_ply(path: &Path, comment: &str, points: &[([f32; 3], [u8; 3])]) -> Result<()> {
    let mut out = format!(
        "ply\nformat binary_little_endian 1.0\ncomment {}\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        comment.replace('\n', " "),
        points.len()
    )
    .into_bytes();
    out.reserve(points.len() * 15);
    for (p, c) in points {
        for v in p {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(c);
    }
    write_bytes_atomic(path, &out)
}

/// Writes an 8-bit RGB image as PNG, atomically.
pub fn write_png_rgb(path: &Path, img: &image::RgbImage) -> Result<()> {
    write_png(path, img)
}

/// Writes `value` to `path` as pretty JSON, atomically. Serialising can only fail on a map with
/// non-string keys, which no type of this crate has; the error still says what was written.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T, what: &str) -> Result<()> {
    let json = serde_json::to_vec_pretty(value)
        .map_err(|e| Error::BadInput(format!("{what} as JSON: {e}")))?;
    write_bytes_atomic(path, &json)
}

/// Parses JSON into `T`; a problem names the key where it is (`matcher.fit.alternations:
/// invalid type ...`), as well as serde's line and column.
pub(crate) fn parse_json<T: serde::de::DeserializeOwned>(
    text: &str,
) -> std::result::Result<T, String> {
    let mut de = serde_json::Deserializer::from_str(text);
    let value = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let at = e.path().to_string();
        if at.is_empty() || at == "." {
            e.into_inner().to_string()
        } else {
            format!("`{at}`: {}", e.into_inner())
        }
    })?;
    de.end().map_err(|e| e.to_string())?;
    Ok(value)
}

/// Whether `name`, read from a list or manifest, is a relative path that stays inside the
/// folder it is joined to: not absolute, no `..`, no empty or hidden components.
pub(crate) fn is_relative_inside(name: &str) -> bool {
    let path = Path::new(name);
    !name.is_empty()
        && !name.contains('\\')
        && path.components().all(|c| match c {
            std::path::Component::Normal(part) => !part.to_string_lossy().starts_with('.'),
            _ => false,
        })
}

/// Whether anything is at `path` (a broken or looping symlink counts: reading it then says why).
pub fn present(path: &Path) -> bool {
    std::fs::symlink_metadata(path).is_ok()
}

/// One line of `reader` into `buf` (cleared first), reading at most `cap` bytes and its
/// newline: the bytes read, 0 at the end; more than `cap` means a longer line, whose rest is
/// still to be read. Streamed readers of lists and results take their lines through this, so
/// an endless line costs `cap` bytes, not the file.
pub(crate) fn read_line_capped(
    reader: &mut impl std::io::BufRead,
    cap: usize,
    buf: &mut Vec<u8>,
) -> std::io::Result<usize> {
    use std::io::{BufRead, Read};
    buf.clear();
    reader.take(cap as u64 + 1).read_until(b'\n', buf)
}

/// Checks that `path` is a regular file of at most `max_bytes` and returns its size. Anything
/// else is refused before it is opened: a FIFO would block forever, a device never end.
pub(crate) fn check_regular_file(path: &Path, max_bytes: u64) -> Result<u64> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.is_dir() {
        return Err(Error::bad_file(path, "is a directory, not a file"));
    }
    if !meta.is_file() {
        return Err(Error::bad_file(
            path,
            "is not a regular file (a FIFO, socket or device)",
        ));
    }
    if meta.len() > max_bytes {
        return Err(Error::bad_file(
            path,
            format!("is {} bytes; at most {max_bytes} are read", meta.len()),
        ));
    }
    Ok(meta.len())
}

/// The bytes of a regular file of at most `max_bytes` (checked before reading, and again while
/// reading, in case it grows).
pub(crate) fn read_bytes_limited(path: &Path, max_bytes: u64) -> Result<Vec<u8>> {
    use std::io::Read;
    let len = check_regular_file(path, max_bytes)?;
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut bytes = Vec::with_capacity(len as usize);
    file.take(max_bytes + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(path, e))?;
    if bytes.len() as u64 > max_bytes {
        return Err(Error::bad_file(
            path,
            format!("grew past {max_bytes} bytes while being read"),
        ));
    }
    Ok(bytes)
}

/// Reads an image file (PNG or JPEG).
pub(crate) fn read_image(path: &Path) -> Result<image::DynamicImage> {
    decode_image(&read_bytes_limited(path, MAX_IMAGE_FILE_BYTES)?, path)
}

/// Decodes an image from its bytes: dimensions from the header first (checked before any
/// allocation), then the pixels; a torn JPEG is an error, not grey pixels. `path` names the
/// input in messages.
pub fn decode_image(bytes: &[u8], path: &Path) -> Result<image::DynamicImage> {
    let reader = || {
        image::ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| Error::io(path, e))
    };
    let probe = reader()?;
    let format = probe.format();
    let (w, h) = probe
        .into_dimensions()
        .map_err(|e| Error::bad_file(path, format!("not a readable image: {e}")))?;
    check_dimensions(path, w, h)?;
    if format == Some(image::ImageFormat::Jpeg) && !jpeg_is_whole(bytes) {
        return Err(Error::bad_file(
            path,
            "JPEG ends before its image data does (torn or truncated file)",
        ));
    }
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_IMAGE_SIDE);
    limits.max_image_height = Some(MAX_IMAGE_SIDE);
    // Four 16-bit channels per pixel, and the decoder's working copy.
    limits.max_alloc = Some(2 * 8 * w as u64 * h as u64 + (16 << 20));
    let mut decoder = reader()?;
    decoder.limits(limits);
    decoder
        .decode()
        .map_err(|e| Error::bad_file(path, format!("cannot decode image: {e}")))
}

/// Whether a JPEG's last scan is followed by its end-of-image marker. Inside entropy-coded
/// data a 0xFF byte is always stuffed or a restart marker, so an EOI after the last start of
/// scan is the real end; decoders fill a torn file's missing blocks with grey instead.
fn jpeg_is_whole(bytes: &[u8]) -> bool {
    let marker = |m: u8| bytes.windows(2).rposition(|w| w == [0xFF, m]);
    match (marker(0xDA), marker(0xD9)) {
        (Some(sos), Some(eoi)) => eoi > sos,
        _ => false,
    }
}

/// Checks an image's sides and pixel count against the limits (relpose::limits).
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
    if w as u64 * h as u64 > MAX_IMAGE_PIXELS {
        return Err(Error::bad_file(
            path,
            format!("image is {w}x{h}; relpose accepts at most {MAX_IMAGE_PIXELS} pixels"),
        ));
    }
    Ok(())
}

/// The channels of an EXR file's first layer, as f32, with the layer's width and height.
pub struct ExrChannels {
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Each channel's name and its `width x height` samples, row-major.
    pub channels: Vec<(String, Vec<f32>)>,
}

impl ExrChannels {
    /// The samples of the channel called `name`, if there is one.
    pub fn get(&self, name: &str) -> Option<&[f32]> {
        self.channels
            .iter()
            .find(|(n, _)| n.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_slice())
    }
}

/// Most channels of an EXR layer read.
const MAX_EXR_CHANNELS: usize = 16;

pub(crate) fn read_exr(path: &Path) -> Result<ExrChannels> {
    decode_exr(&read_bytes_limited(path, MAX_IMAGE_FILE_BYTES)?, path)
}

/// Decodes an EXR from its bytes: every layer's size and channel count are checked from the
/// headers before the pixels are decoded. `path` names the input in messages.
pub fn decode_exr(bytes: &[u8], path: &Path) -> Result<ExrChannels> {
    let bad = |e: exr::error::Error| Error::bad_file(path, format!("cannot read EXR: {e}"));
    let meta =
        exr::meta::MetaData::read_from_buffered(std::io::Cursor::new(bytes), false).map_err(bad)?;
    for header in meta.headers.iter() {
        let size = header.layer_size;
        let side = |v: usize| u32::try_from(v).unwrap_or(u32::MAX);
        check_dimensions(path, side(size.0), side(size.1))?;
        if header.channels.list.len() > MAX_EXR_CHANNELS {
            return Err(Error::bad_file(
                path,
                format!(
                    "EXR layer has {} channels; at most {MAX_EXR_CHANNELS} are read",
                    header.channels.list.len()
                ),
            ));
        }
    }
    if meta.headers.len() > MAX_EXR_CHANNELS {
        return Err(Error::bad_file(
            path,
            format!(
                "EXR has {} layers; at most {MAX_EXR_CHANNELS} are read",
                meta.headers.len()
            ),
        ));
    }
    let image = exr::prelude::read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .non_parallel()
        .from_buffered(std::io::Cursor::new(bytes))
        .map_err(bad)?;
    // Its size was checked with every layer's header above.
    let layer = image.layer_data;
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
    /// 32-bit floats.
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
    let mut bytes = std::io::Cursor::new(Vec::new());
    Image::from_layer(layer)
        .write()
        .non_parallel()
        .to_buffered(&mut bytes)
        .map_err(|e| Error::bad_file(path, format!("writing EXR: {e}")))?;
    write_bytes_atomic(path, bytes.get_ref())
}

/// Reads a text file of at most `max_bytes`, refusing anything that is not a regular file (a
/// FIFO would block forever) and checking the size before reading.
pub(crate) fn read_text_limited(path: &Path, max_bytes: u64) -> Result<String> {
    let bytes = read_bytes_limited(path, max_bytes)?;
    String::from_utf8(bytes).map_err(|_| Error::bad_file(path, "is not UTF-8 text"))
}
