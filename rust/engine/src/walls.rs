//! Kinematic walls: the drum (a circle seen from inside, rotating at an imposed Ω) and fixed
//! straight segments (tests, other containers). Walls have no mass: their motion is imposed, so
//! their Delassus contribution is zero and the solver sees them as one read-only body.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Drum {
    pub radius: f64,
    /// Imposed angular velocity, rad/s, counter-clockwise positive.
    pub omega: f64,
}

/// A fixed segment from `a` to `b`; grains touch it from either side.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    pub a: [f64; 2],
    pub b: [f64; 2],
}

impl Segment {
    /// Closest point of the segment to `p`.
    pub fn closest_point(&self, p: [f64; 2]) -> [f64; 2] {
        let (ex, ey) = (self.b[0] - self.a[0], self.b[1] - self.a[1]);
        let len2 = ex * ex + ey * ey;
        let s = if len2 > 0.0 {
            (((p[0] - self.a[0]) * ex + (p[1] - self.a[1]) * ey) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        [self.a[0] + s * ex, self.a[1] + s * ey]
    }
}

/// What the `j` side of a contact is. Encoded in records as j = -1 (drum) or -2-k (segment k).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Partner {
    Grain(u32),
    Drum,
    Segment(u32),
}

impl Partner {
    /// Sort/cache key component: grains first by slot, then walls.
    pub fn code(self) -> u32 {
        match self {
            Partner::Grain(j) => j,
            Partner::Drum => u32::MAX,
            Partner::Segment(k) => u32::MAX - 1 - k,
        }
    }

    pub fn from_code(code: u32, n_segments: u32) -> Partner {
        if code == u32::MAX {
            Partner::Drum
        } else if code >= u32::MAX - n_segments {
            Partner::Segment(u32::MAX - 1 - code)
        } else {
            Partner::Grain(code)
        }
    }

    pub fn is_wall(self) -> bool {
        !matches!(self, Partner::Grain(_))
    }
}
