//! The byte layout of the `#[repr(C)]` records the host uploads to the shaders, as data: each
//! field's name (the matching WGSL member's), offset and size, so that a test can compare them
//! with naga's layout of the WGSL struct instead of a comment promising they agree.

/// One field of a host record: name, byte offset, byte size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FieldLayout {
    /// The field's name, the same as the WGSL struct member's.
    pub name: &'static str,
    /// Byte offset in the record.
    pub offset: usize,
    /// Byte size.
    pub size: usize,
}

/// The size of the field that `f` projects to.
pub(crate) fn field_size<T, F>(_: fn(&T) -> &F) -> usize {
    std::mem::size_of::<F>()
}

/// The [`FieldLayout`] of each named field of a `#[repr(C)]` struct, in order.
macro_rules! field_layouts {
    ($t:ty; $($f:ident),+ $(,)?) => {
        vec![$($crate::gpu::FieldLayout {
            name: stringify!($f),
            offset: std::mem::offset_of!($t, $f),
            size: $crate::gpu::layout::field_size(|s: &$t| &s.$f),
        }),+]
    };
}
pub(crate) use field_layouts;
