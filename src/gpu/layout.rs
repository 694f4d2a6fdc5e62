//! How a `#[repr(C)]` host struct that a kernel reads is laid out, for the check against the
//! WGSL struct it mirrors (the kernel table above the modules, `tests/shaders.rs`). Each module that
//! dispatches a kernel says its structs' layouts with `host_layout!`.

/// A `#[repr(C)]` host struct as Rust lays it out, for comparison with its WGSL struct.
#[derive(Clone, Debug)]
pub struct HostLayout {
    /// The struct's name in the kernel's WGSL.
    pub wgsl: &'static str,
    /// `size_of` the Rust struct, bytes.
    pub size: usize,
    /// Every field: name, byte offset, byte size (names starting with `_` are padding).
    pub fields: Vec<(&'static str, usize, usize)>,
}

/// The layout of a host struct, listing every field (the check sums their sizes, so one left
/// out is noticed).
macro_rules! host_layout {
    ($wgsl:literal, $ty:ty { $($field:ident),* $(,)? }) => {{
        fn field_size<T, F>(_: fn(&T) -> &F) -> usize {
            std::mem::size_of::<F>()
        }
        $crate::gpu::layout::HostLayout {
            wgsl: $wgsl,
            size: std::mem::size_of::<$ty>(),
            fields: vec![$((
                stringify!($field),
                std::mem::offset_of!($ty, $field),
                field_size(|s: &$ty| &s.$field),
            )),*],
        }
    }};
}
pub(crate) use host_layout;
