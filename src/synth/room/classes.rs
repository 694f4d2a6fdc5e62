//! The 15 semantic classes of DESIGN.md §3: names, and constants for the class indices.

/// The 15 semantic classes of DESIGN.md §3, in order (kept beside their colours, in
/// `scan::sheet`, which the pictures name them by).
pub use crate::scan::sheet::CLASSES;

/// Class indices that code refers to by name.
pub mod class {
    /// The ceiling.
    pub const CEILING: u8 = 0;
    /// Walls.
    pub const WALL: u8 = 1;
    /// The floor.
    pub const FLOOR: u8 = 2;
    pub(crate) const WINDOW: u8 = 3;
    pub(crate) const BED: u8 = 4;
    pub(crate) const DOOR: u8 = 5;
    pub(crate) const CABINET: u8 = 6;
    pub(crate) const CHAIR: u8 = 7;
    pub(crate) const SOFA: u8 = 8;
    pub(crate) const TELEVISION: u8 = 9;
    pub(crate) const TABLE: u8 = 10;
    pub(crate) const OBJECT: u8 = 11;
    pub(crate) const COMPUTER: u8 = 12;
    pub(crate) const LAMP: u8 = 13;
    pub(crate) const CURTAIN: u8 = 14;
}
