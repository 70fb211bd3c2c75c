//! The in-memory point cloud.

use nalgebra::Point3;

use crate::CloudError;

/// A named per-point scalar, such as `"density"`: one value per point.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Property {
    /// The name, as it appears in a PLY header (no whitespace; not `x`, `y`, `z`).
    pub name: String,
    /// One value per point, in point order.
    pub values: Vec<f64>,
}

/// A set of 3D points in the world frame, with optional per-point scalar
/// properties.
///
/// The fields are public for easy construction and iteration; the invariant
/// that every property has `points.len()` values is checked by
/// [`PointCloud::with_property`], [`PointCloud::validate`] and the writers.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointCloud {
    /// The points, in the world frame.
    pub points: Vec<Point3<f64>>,
    /// Per-point scalar properties, in file order.
    pub properties: Vec<Property>,
}

impl PointCloud {
    /// A cloud of `points` without properties.
    pub fn new(points: Vec<Point3<f64>>) -> Self {
        Self {
            points,
            properties: Vec::new(),
        }
    }

    /// Returns the cloud with the property `name` set to `values` (added, or
    /// replaced if it already exists).
    ///
    /// # Errors
    /// [`CloudError::PropertyLength`] if `values.len() != self.len()`,
    /// [`CloudError::InvalidPropertyName`] if `name` is empty, contains
    /// whitespace or is one of the coordinate names `x`, `y`, `z`.
    pub fn with_property(
        mut self,
        name: impl Into<String>,
        values: Vec<f64>,
    ) -> Result<Self, CloudError> {
        self.set_property(name, values)?;
        Ok(self)
    }

    /// Sets the property `name` to `values` in place (added, or replaced if it
    /// already exists). Same errors as [`PointCloud::with_property`].
    pub fn set_property(
        &mut self,
        name: impl Into<String>,
        values: Vec<f64>,
    ) -> Result<(), CloudError> {
        let name = name.into();
        check_property_name(&name)?;
        if values.len() != self.points.len() {
            return Err(CloudError::PropertyLength {
                name,
                expected: self.points.len(),
                got: values.len(),
            });
        }
        match self.properties.iter_mut().find(|p| p.name == name) {
            Some(p) => p.values = values,
            None => self.properties.push(Property { name, values }),
        }
        Ok(())
    }

    /// The values of property `name`, if the cloud has it.
    pub fn property(&self, name: &str) -> Option<&[f64]> {
        self.properties
            .iter()
            .find(|p| p.name == name)
            .map(|p| p.values.as_slice())
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the cloud has no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Keeps the points (and their property values) where `keep[i]` is true; points past
    /// the end of `keep` are kept. Returns how many went.
    pub fn retain_mask(&mut self, keep: &[bool]) -> usize {
        fn retain_by_index<T>(v: &mut Vec<T>, keep: &[bool]) {
            let mut i = 0;
            v.retain(|_| {
                i += 1;
                keep.get(i - 1).copied().unwrap_or(true)
            });
        }
        let before = self.points.len();
        retain_by_index(&mut self.points, keep);
        for p in &mut self.properties {
            retain_by_index(&mut p.values, keep);
        }
        before - self.points.len()
    }

    /// The axis-aligned bounding box `(min, max)`, or `None` for an empty cloud.
    /// NaN coordinates are ignored.
    pub fn bounds(&self) -> Option<(Point3<f64>, Point3<f64>)> {
        let first = *self.points.first()?;
        Some(
            self.points
                .iter()
                .fold((first, first), |(lo, hi), p| (lo.inf(p), hi.sup(p))),
        )
    }

    /// Checks the invariants the writers rely on: every property has one value
    /// per point and a valid, unique name.
    pub fn validate(&self) -> Result<(), CloudError> {
        for (i, p) in self.properties.iter().enumerate() {
            check_property_name(&p.name)?;
            if self.properties[..i].iter().any(|q| q.name == p.name) {
                return Err(CloudError::InvalidPropertyName {
                    name: p.name.clone(),
                    reason: "used twice".into(),
                });
            }
            if p.values.len() != self.points.len() {
                return Err(CloudError::PropertyLength {
                    name: p.name.clone(),
                    expected: self.points.len(),
                    got: p.values.len(),
                });
            }
        }
        Ok(())
    }
}

impl From<Vec<Point3<f64>>> for PointCloud {
    fn from(points: Vec<Point3<f64>>) -> Self {
        Self::new(points)
    }
}

fn check_property_name(name: &str) -> Result<(), CloudError> {
    let reason = if name.is_empty() {
        "it is empty"
    } else if name.chars().any(|c| c.is_whitespace() || c.is_control()) {
        "it contains whitespace or control characters"
    } else if matches!(name, "x" | "y" | "z") {
        "x, y and z are the point coordinates"
    } else {
        return Ok(());
    };
    Err(CloudError::InvalidPropertyName {
        name: name.to_owned(),
        reason: reason.into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retain_mask_keeps_points_and_properties_together() {
        let mut c = PointCloud::new(vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(2.0, 0.0, 0.0),
        ])
        .with_property("density", vec![0.1, 0.2, 0.3])
        .unwrap();
        assert_eq!(c.retain_mask(&[true, false]), 1);
        assert_eq!(c.points.len(), 2);
        assert_eq!(c.points[1].x, 2.0);
        assert_eq!(c.property("density").unwrap(), &[0.1, 0.3]);
        c.validate().unwrap();
    }

    fn cloud() -> PointCloud {
        PointCloud::new(vec![
            Point3::new(0.0, 2.0, -1.0),
            Point3::new(1.0, -3.0, 0.5),
        ])
    }

    #[test]
    fn properties_are_added_replaced_and_checked() {
        let c = cloud().with_property("density", vec![0.5, 0.9]).unwrap();
        assert_eq!(c.property("density"), Some(&[0.5, 0.9][..]));
        let c = c.with_property("density", vec![1.0, 2.0]).unwrap();
        assert_eq!(c.properties.len(), 1);
        assert_eq!(c.property("density"), Some(&[1.0, 2.0][..]));
        assert!(c.property("nope").is_none());
        assert!(matches!(
            cloud().with_property("d", vec![1.0]),
            Err(CloudError::PropertyLength {
                expected: 2,
                got: 1,
                ..
            })
        ));
        for bad in ["", "a b", "x"] {
            assert!(matches!(
                cloud().with_property(bad, vec![1.0, 2.0]),
                Err(CloudError::InvalidPropertyName { .. })
            ));
        }
    }

    #[test]
    fn bounds_and_len() {
        let c = cloud();
        assert_eq!(c.len(), 2);
        assert!(!c.is_empty());
        let (lo, hi) = c.bounds().unwrap();
        assert_eq!(lo, Point3::new(0.0, -3.0, -1.0));
        assert_eq!(hi, Point3::new(1.0, 2.0, 0.5));
        assert!(PointCloud::default().bounds().is_none());
    }

    #[test]
    fn validate_catches_hand_built_mistakes() {
        let mut c = cloud();
        c.properties.push(Property {
            name: "a".into(),
            values: vec![1.0],
        });
        assert!(matches!(
            c.validate(),
            Err(CloudError::PropertyLength { .. })
        ));
        let mut c = cloud();
        for _ in 0..2 {
            c.properties.push(Property {
                name: "a".into(),
                values: vec![1.0, 2.0],
            });
        }
        assert!(matches!(
            c.validate(),
            Err(CloudError::InvalidPropertyName { .. })
        ));
    }
}
