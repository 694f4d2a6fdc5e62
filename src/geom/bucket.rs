//! The overlap buckets of the paper's table (DESIGN.md §5-6): high [0.5, 1], medium
//! [0.1, 0.5) and no overlap [0, 0.1), named in files and tables as the paper writes them.

use std::fmt;

/// An overlap bucket; ordered as the table lists them (high first).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Bucket {
    /// Overlap in [0.5, 1].
    High,
    /// Overlap in [0.1, 0.5).
    Medium,
    /// Overlap in [0, 0.1): (almost) no overlap.
    Low,
}

impl Bucket {
    /// The three buckets, highest overlap first.
    pub const ALL: [Bucket; 3] = [Bucket::High, Bucket::Medium, Bucket::Low];

    /// The bucket of an overlap ratio.
    pub fn of(overlap: f32) -> Bucket {
        if overlap >= 0.5 {
            Bucket::High
        } else if overlap >= 0.1 {
            Bucket::Medium
        } else {
            Bucket::Low
        }
    }

    /// The name in pair lists, results and tables: `[0.5,1]`, `[0.1,0.5)`, `[0,0.1)`.
    pub fn name(self) -> &'static str {
        match self {
            Bucket::High => "[0.5,1]",
            Bucket::Medium => "[0.1,0.5)",
            Bucket::Low => "[0,0.1)",
        }
    }

    /// The bucket of a name as [`Bucket::name`] writes it.
    pub fn parse(name: &str) -> Option<Bucket> {
        Bucket::ALL.into_iter().find(|b| b.name() == name)
    }

    /// Position in the table's order (0 = high), for per-bucket arrays.
    pub fn index(self) -> usize {
        self as usize
    }
}

impl fmt::Display for Bucket {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl serde::Serialize for Bucket {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> serde::Deserialize<'de> for Bucket {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Bucket, D::Error> {
        let name = String::deserialize(d)?;
        Bucket::parse(&name).ok_or_else(|| {
            serde::de::Error::custom(format!(
                "bucket {name:?}; expected one of {:?}",
                Bucket::ALL.map(Bucket::name)
            ))
        })
    }
}
