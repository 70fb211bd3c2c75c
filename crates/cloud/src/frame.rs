//! Coordinate frames of point and curve files.

use std::fmt;
use std::str::FromStr;

use nalgebra::Point3;

use crate::CloudError;

/// Half the side of the original NEF's voxel cube: the grid spans `[-1.2, 1.2]^3`.
const NEF_HALF_EXTENT: f64 = 1.2;
/// Number of voxels per side of the original NEF's grid.
const NEF_GRID: f64 = 256.0;

/// The coordinate frame a file's coordinates are stored in.
///
/// Everything in memory is in the world frame (the NEF object frame, where
/// the object fills the unit cube). A frame only describes how coordinates are
/// stored in a file, and converts to and from the world frame.
///
/// The original NEF code queries its field on a 256^3 grid over `[-1.2, 1.2]^3`
/// and stores *voxel indices* in `(y, x, z)` order. Both voxel frames swap that
/// order back to `(x, y, z)`; they differ in the index-to-world map:
///
/// | frame | world coordinate of index `v` |
/// |---|---|
/// | [`Frame::NefVoxel256`] | `v / 256 * 2.4 - 1.2` (what the original code does; off by one voxel) |
/// | [`Frame::NefVoxel256Exact`] | `-1.2 + v * 2.4 / 255` (the true centre of voxel `v`) |
///
/// Use `NefVoxel256` to read the original's files as it interprets them (its
/// published scores depend on it); use `NefVoxel256Exact` for the geometry the
/// grid actually sampled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Frame {
    /// World coordinates, stored as they are.
    #[default]
    World,
    /// Original NEF voxel indices, `(y, x, z)` order, `world = v / 256 * 2.4 - 1.2`.
    NefVoxel256,
    /// Original NEF voxel indices, `(y, x, z)` order, `world = -1.2 + v * 2.4 / 255`.
    NefVoxel256Exact,
}

impl Frame {
    /// All frames, in a fixed order (for help texts and tests).
    pub const ALL: [Frame; 3] = [Frame::World, Frame::NefVoxel256, Frame::NefVoxel256Exact];

    /// The frame's name as used in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Frame::World => "world",
            Frame::NefVoxel256 => "nef-voxel256",
            Frame::NefVoxel256Exact => "nef-voxel256-exact",
        }
    }

    /// World units per file unit (one voxel for the voxel frames, 1 for the
    /// world frame). Distances measured in the file's units (such as the
    /// original fitter's thresholds, in voxels) scale to world by this factor.
    pub fn world_per_unit(self) -> f64 {
        match self {
            Frame::World => 1.0,
            Frame::NefVoxel256 => 2.0 * NEF_HALF_EXTENT / NEF_GRID,
            Frame::NefVoxel256Exact => 2.0 * NEF_HALF_EXTENT / (NEF_GRID - 1.0),
        }
    }

    /// Converts a point stored in this frame to world coordinates.
    pub fn to_world(self, p: &Point3<f64>) -> Point3<f64> {
        match self {
            Frame::World => *p,
            // File order is (y, x, z): swap the first two back.
            Frame::NefVoxel256 => Point3::new(
                voxel_to_world(p.y),
                voxel_to_world(p.x),
                voxel_to_world(p.z),
            ),
            Frame::NefVoxel256Exact => Point3::new(
                voxel_to_world_exact(p.y),
                voxel_to_world_exact(p.x),
                voxel_to_world_exact(p.z),
            ),
        }
    }

    /// Converts a world point to this frame; the inverse of [`Frame::to_world`]
    /// (up to floating-point rounding).
    pub fn from_world(self, p: &Point3<f64>) -> Point3<f64> {
        match self {
            Frame::World => *p,
            Frame::NefVoxel256 => Point3::new(
                world_to_voxel(p.y),
                world_to_voxel(p.x),
                world_to_voxel(p.z),
            ),
            Frame::NefVoxel256Exact => Point3::new(
                world_to_voxel_exact(p.y),
                world_to_voxel_exact(p.x),
                world_to_voxel_exact(p.z),
            ),
        }
    }
}

// Written exactly as the original computes it, so reading its files
// reproduces its coordinates bit for bit.
fn voxel_to_world(v: f64) -> f64 {
    v / NEF_GRID * (2.0 * NEF_HALF_EXTENT) - NEF_HALF_EXTENT
}

fn world_to_voxel(w: f64) -> f64 {
    (w + NEF_HALF_EXTENT) / (2.0 * NEF_HALF_EXTENT) * NEF_GRID
}

fn voxel_to_world_exact(v: f64) -> f64 {
    -NEF_HALF_EXTENT + v * (2.0 * NEF_HALF_EXTENT) / (NEF_GRID - 1.0)
}

fn world_to_voxel_exact(w: f64) -> f64 {
    (w + NEF_HALF_EXTENT) * (NEF_GRID - 1.0) / (2.0 * NEF_HALF_EXTENT)
}

impl fmt::Display for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Frame {
    type Err = CloudError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Frame::ALL
            .into_iter()
            .find(|f| f.name() == s)
            .ok_or_else(|| CloudError::UnknownFrame { name: s.to_owned() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn voxel256_matches_original_map_and_swaps_axes() {
        let w = Frame::NefVoxel256.to_world(&Point3::new(126.0, 178.0, 170.0));
        assert_eq!(w.x, 178.0 / 256.0 * 2.4 - 1.2);
        assert_eq!(w.y, 126.0 / 256.0 * 2.4 - 1.2);
        assert_eq!(w.z, 170.0 / 256.0 * 2.4 - 1.2);
    }

    #[test]
    fn exact_frame_maps_grid_ends_to_cube_faces() {
        let lo = Frame::NefVoxel256Exact.to_world(&Point3::new(0.0, 0.0, 0.0));
        let hi = Frame::NefVoxel256Exact.to_world(&Point3::new(255.0, 255.0, 255.0));
        assert!((lo - Point3::new(-1.2, -1.2, -1.2)).norm() < 1e-15);
        assert!((hi - Point3::new(1.2, 1.2, 1.2)).norm() < 1e-15);
        // The original map stops one voxel short of +1.2.
        let hi_orig = Frame::NefVoxel256.to_world(&Point3::new(255.0, 255.0, 255.0));
        assert!((hi_orig.x - (1.2 - 2.4 / 256.0)).abs() < 1e-15);
    }

    #[test]
    fn from_world_inverts_to_world() {
        let p = Point3::new(0.1234, -0.77, 1.05);
        for f in Frame::ALL {
            let back = f.to_world(&f.from_world(&p));
            assert!((back - p).norm() < 1e-14, "{f}");
            let v = Point3::new(12.5, 200.0, 3.0);
            assert!((f.from_world(&f.to_world(&v)) - v).norm() < 1e-12, "{f}");
        }
    }

    #[test]
    fn names_round_trip() {
        for f in Frame::ALL {
            assert_eq!(f.to_string().parse::<Frame>().unwrap(), f);
        }
        let err = "voxel".parse::<Frame>().unwrap_err();
        assert!(err.to_string().contains("voxel"));
    }

    #[test]
    fn world_per_unit_is_voxel_size() {
        assert_eq!(Frame::World.world_per_unit(), 1.0);
        assert!((Frame::NefVoxel256.world_per_unit() - 0.009375).abs() < 1e-16);
    }
}
