//! The silhouette filter: drops extracted points that are edges of the images only because
//! they lie on the silhouette of a curved face.
//!
//! A sharp edge is an edge pixel from a broad set of view directions. A point on a curved face
//! is one only where it lies on the silhouette, that is, from directions perpendicular to the
//! face normal. So the mean `d d^T` of the directions `d` of the views in which a point falls
//! on an edge pixel has one eigenvalue near 0 and two large ones. Where the views have object
//! masks (`View::alpha`), a silhouette also lies on the object's outline in the image, while a
//! sharp edge shows inside it too. And where the views have masks, their visual hull tells
//! which views see a point at all: a true edge is an edge in most of them, a silhouette only
//! in the few that graze its face.

use kiddo::SquaredEuclidean;
use kiddo::immutable::float::kdtree::ImmutableKdTree;
use nef_cloud::PointCloud;
use nef_data::Scene;
use nef_geometry::Point3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::consistency::{ViewConsistency, outline_band};
use crate::sampler::{BackProjection, dilated_masks, for_each_seeing_view};

/// The silhouette filter's settings; [`SilhouetteFilter::apply`] runs it.
///
/// A point goes when the smallest eigenvalue of its hits' `d d^T` is below `min_spread` and
/// the middle one above it (a small cluster of directions, e.g. an edge seen from few views,
/// stays), or, where the views have masks, when fewer than `min_inner_fraction` of the views
/// that see it show an edge pixel there away from the outline (farther than
/// `outline_band_px`), or when the views that see it past the masks' visual hull show it as
/// an edge in fewer than `min_visible_share` of them (weighted by how squarely each looks at
/// it). Points that fewer than 8 views see past the hull (inside it, or in concave corners the
/// hull fills) stay when they lie on a run of edge points: at least
/// `min_unseen_neighbours` others within `unseen_radius` point spacings; alone, they are the
/// field's haze inside the object.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SilhouetteFilter {
    /// Eigenvalue threshold (uniform directions give 1/3 each).
    pub min_spread: f64,
    /// Edge pixels are above this value.
    pub edge_threshold: f32,
    /// Dilation of the edge maps (pixels).
    pub dilate_px: u32,
    /// Share of the seeing views that must show the point as an edge inside the outline
    /// (0 turns the outline test off).
    pub min_inner_fraction: f64,
    /// Edge pixels this close to the mask's outline (pixels) count as on it.
    pub outline_band_px: u32,
    /// Share of the views that see the point past the visual hull that must show it as an
    /// edge (0 turns the test off; needs masks).
    #[serde(default)]
    pub min_visible_share: f64,
    /// Fewest other points within `unseen_radius` that a point no 8 views see must have
    /// (0 keeps them all; part of the visible-share test).
    #[serde(default)]
    pub min_unseen_neighbours: usize,
    /// The radius of that count, in point spacings (`nef_curves::estimate_spacing`, the
    /// fitter's: the median distance of a point to its nearest distinct neighbour).
    #[serde(default)]
    pub unseen_radius: f64,
}

impl Default for SilhouetteFilter {
    /// The spread test, measured on ABC 00000006 (drops 3 of its 5163 points within 0.01 of
    /// the GT) and the synthetic cylinder (drops 5368 of its 6905 points farther than that).
    /// The outline test at 0.06 (3 of 50 views): on the 26 synthetic objects' points it
    /// raised the mean NEF F of the fitted curves from 0.889 to 0.907 (cylinder 0.73 -> 0.91,
    /// frustum 0.74 -> 0.88), with the line-only mean 0.9996 -> 0.9985; 0.1 raised the mean
    /// to 0.914 but cost the line-only objects up to 4 % (pyramid) and 00000006 2.8 %.
    /// The visible-share test at 0.3 (edge pixels above 0.3), `cargo xtask eval`: synthetic
    /// mean NEF F 0.972 -> 0.983 (rounded block 0.894 -> 0.961, block-and-cylinder 0.839 ->
    /// 0.916), at the cost of 00000006's completeness (2.80 -> 2.93) and the cone (0.854 ->
    /// 0.845). With edge pixels above 0.5 it also cut faint true creases of 00000006
    /// (completeness 2.89 -> 3.48 on an earlier run's points).
    /// Unseen points with fewer than 3 others within 4 spacings go: refitting the 28 eval
    /// clouds, synthetic mean NEF F 0.9830 -> 0.9842 and curve recall 0.957 -> 0.970
    /// (rounded block 0.959 -> 0.978, block-and-cylinder 0.917 -> 0.942), 00000006 unchanged,
    /// the cone 0.845 -> 0.828; 6 others or 5 spacings cut concave edges (stepped tower).
    fn default() -> Self {
        Self {
            min_spread: 0.1,
            edge_threshold: 0.3,
            dilate_px: 1,
            min_inner_fraction: 0.06,
            outline_band_px: 2,
            min_visible_share: 0.3,
            min_unseen_neighbours: 3,
            unseen_radius: 4.0,
        }
    }
}

impl SilhouetteFilter {
    /// Whether the filter uses object masks (load the scene with `LoadOptions::load_alpha`).
    pub fn uses_masks(&self) -> bool {
        self.min_inner_fraction > 0.0 || self.min_visible_share > 0.0
    }

    /// Drops the points of `cloud` that look like silhouettes in `scene`'s edge maps; returns
    /// how many went.
    pub fn apply(&self, scene: &Scene, cloud: &mut PointCloud) -> usize {
        let masked = scene.views.iter().any(|v| v.alpha.is_some());
        let outline = masked && self.uses_masks();
        let band = if outline { self.outline_band_px } else { 0 };
        let stats = edge_view_stats(scene, &cloud.points, &self.edge_maps(), band);
        let keep: Vec<bool> = stats
            .iter()
            .map(|s| {
                let flat = s.spread[0] < self.min_spread && s.spread[1] > self.min_spread;
                let outline_only =
                    outline && (s.inner_hits as f64) < self.min_inner_fraction * s.seen as f64;
                !(flat || outline_only)
            })
            .collect();
        let dropped = cloud.retain_mask(&keep);
        dropped + self.drop_unseen_edges(scene, cloud)
    }

    /// The visible-share test (none without masks); returns how many points went.
    fn drop_unseen_edges(&self, scene: &Scene, cloud: &mut PointCloud) -> usize {
        if self.min_visible_share <= 0.0 || cloud.points.is_empty() {
            return 0;
        }
        let test = ViewConsistency {
            edge_threshold: self.edge_threshold,
            ..ViewConsistency::default()
        };
        let Some(support) = test.point_support(scene, &cloud.points) else {
            return 0;
        };
        let mut keep: Vec<bool> = support
            .iter()
            .map(|s| s.share.is_none_or(|f| f >= self.min_visible_share))
            .collect();
        // The unseen points alone among those that stay.
        if self.min_unseen_neighbours > 0 && self.unseen_radius > 0.0 {
            let (kept, index): (Vec<Point3<f64>>, Vec<usize>) = cloud
                .points
                .iter()
                .zip(&keep)
                .enumerate()
                .filter(|(_, (_, k))| **k)
                .map(|(i, (p, _))| (*p, i))
                .unzip();
            // Fewer than two distinct points say nothing of which are alone.
            if let Ok(spacing) = nef_curves::estimate_spacing(&kept) {
                let counts = neighbour_counts(&kept, self.unseen_radius * spacing);
                for (&i, n) in index.iter().zip(counts) {
                    if support[i].share.is_none() && n < self.min_unseen_neighbours {
                        keep[i] = false;
                    }
                }
            }
        }
        let dropped = cloud.retain_mask(&keep);
        tracing::debug!(
            dropped,
            "silhouette filter: points that the views seeing them do not show as edges, and \
             unseen ones alone"
        );
        dropped
    }

    /// Which pixels count as edges (the back-projection's settings; its grid is not used).
    fn edge_maps(&self) -> BackProjection {
        BackProjection {
            resolution: 1,
            edge_threshold: self.edge_threshold,
            dilate_px: self.dilate_px,
            min_view_fraction: 0.0,
        }
    }
}

/// How many other points lie within `radius` of each point.
fn neighbour_counts(points: &[Point3<f64>], radius: f64) -> Vec<usize> {
    let raw: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
    let tree = ImmutableKdTree::<f64, u32, 3, 32>::new_from_slice(&raw);
    let r2 = radius * radius;
    raw.par_iter()
        .enumerate()
        .map(|(i, q)| {
            tree.within_unsorted::<SquaredEuclidean>(q, r2)
                .iter()
                .filter(|n| n.item as usize != i && n.distance < r2)
                .count()
        })
        .collect()
}

/// What the edge maps say of one point, over the views that see it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct EdgeViewStats {
    /// Views that see the point (it projects inside the image).
    seen: usize,
    /// Views in which it falls on a (dilated) edge pixel away from the object's outline
    /// (every hit, in views without a mask).
    inner_hits: usize,
    /// Views in which it falls on one within the outline band of the view's mask.
    outline_hits: usize,
    /// Eigenvalues (ascending) of the mean `d d^T` of the unit view directions `d` of all
    /// hits; zero without hits.
    spread: [f64; 3],
}

impl EdgeViewStats {
    /// Views in which the point falls on an edge pixel.
    fn hits(&self) -> usize {
        self.inner_hits + self.outline_hits
    }
}

/// The [`EdgeViewStats`] of each point, in one walk over the views: edge pixels are those above
/// `settings.edge_threshold`, dilated by `settings.dilate_px`; the outline band is `band_px`
/// wide on each side of a view's mask (`View::alpha`) outline (0: no band, every hit inner).
fn edge_view_stats(
    scene: &Scene,
    points: &[Point3<f64>],
    settings: &BackProjection,
    band_px: u32,
) -> Vec<EdgeViewStats> {
    let masks = dilated_masks(scene, settings);
    let bands: Vec<Option<Vec<bool>>> = scene
        .views
        .par_iter()
        .map(|v| {
            v.alpha
                .as_ref()
                .filter(|_| band_px > 0)
                .map(|a| outline_band(&a.data, a.width, a.height, band_px))
        })
        .collect();
    points
        .par_iter()
        .map(|p| {
            let mut stats = EdgeViewStats::default();
            let mut m = nalgebra::Matrix3::<f64>::zeros();
            for_each_seeing_view(scene, &masks, p, |index, view, pixel, on_edge| {
                stats.seen += 1;
                if !on_edge {
                    return;
                }
                let d = (p - view.camera.pose.center()).normalize();
                m += d * d.transpose();
                if bands[index].as_ref().is_some_and(|b| b[pixel]) {
                    stats.outline_hits += 1;
                } else {
                    stats.inner_hits += 1;
                }
            });
            let hits = stats.hits();
            if hits > 0 {
                let e = (m / hits as f64).symmetric_eigenvalues();
                stats.spread = [e[0], e[1], e[2]];
                stats.spread.sort_by(f64::total_cmp);
            }
            stats
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{wire_cube_points, wire_cube_scene};

    /// Every pixel a dense sample of the solid cube `[0.25, 0.75]^3` projects to.
    fn solid_cube_mask(cam: &nef_geometry::Camera) -> nef_data::EdgeMap {
        let (w, h) = (cam.width(), cam.height());
        let mut data = vec![0.0f32; (w * h) as usize];
        let n = 60;
        for a in 0..=n {
            for b in 0..=n {
                for c in 0..=n {
                    let f = |k: i32| 0.25 + 0.5 * f64::from(k) / f64::from(n);
                    let p = Point3::new(f(a), f(b), f(c));
                    if let Some(uv) = cam.project(&p)
                        && uv.x >= 0.0
                        && uv.y >= 0.0
                        && uv.x < f64::from(w)
                        && uv.y < f64::from(h)
                    {
                        data[uv.y as usize * w as usize + uv.x as usize] = 1.0;
                    }
                }
            }
        }
        nef_data::EdgeMap::new(w, h, data).unwrap_or_else(|e| panic!("{e}"))
    }

    fn outline_hits(
        scene: &Scene,
        points: &[Point3<f64>],
        settings: &BackProjection,
    ) -> Vec<[usize; 3]> {
        edge_view_stats(scene, points, settings, 2)
            .into_iter()
            .map(|s| [s.seen, s.inner_hits, s.outline_hits])
            .collect()
    }

    #[test]
    fn outline_hits_tell_silhouettes_from_edges() {
        let mut scene = wire_cube_scene(40, 200).unwrap_or_else(|e| panic!("{e}"));
        let settings = SilhouetteFilter::default().edge_maps();
        let on: Vec<Point3<f64>> = wire_cube_points().into_iter().step_by(61).collect();
        // Without masks every hit counts as inside the outline.
        for [seen, inner, outline] in outline_hits(&scene, &on, &settings) {
            assert_eq!(outline, 0);
            assert!(inner > seen / 2, "{inner} of {seen}");
        }
        for v in &mut scene.views {
            v.alpha = Some(solid_cube_mask(&v.camera));
        }
        // A cube edge lies inside the outline in a good share of the views (it is on the
        // outline where one of its faces is hidden); only near the corners less often.
        let hits = outline_hits(&scene, &on, &settings);
        let inside = hits
            .iter()
            .filter(|[seen, inner, _]| inner * 4 >= *seen)
            .count();
        assert!(
            inside * 10 >= hits.len() * 9,
            "{inside} of {}: {hits:?}",
            hits.len()
        );
        assert!(
            hits.iter().all(|[seen, inner, _]| inner * 10 >= *seen),
            "{hits:?}"
        );
        // Edge maps that are the outline itself, as a curved face's silhouette is: every hit
        // is on the outline.
        for v in &mut scene.views {
            let a = v.alpha.as_ref().unwrap_or_else(|| panic!());
            let band = outline_band(&a.data, a.width, a.height, 1);
            v.edge.data = band.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
        }
        let hits = outline_hits(&scene, &on, &settings);
        assert!(hits.iter().any(|h| h[2] > 0));
        assert!(hits.iter().all(|h| h[1] == 0), "{hits:?}");
    }

    /// The wire cube's scene with the solid cube's masks: at 400 px a mask pixel is about a
    /// hull cell wide, as in the pipeline's scenes; the masks are exact at the pixel centres,
    /// as a render's alpha is.
    fn masked_cube_scene() -> Scene {
        let mut scene = wire_cube_scene(100, 400).unwrap_or_else(|e| panic!("{e}"));
        let cube = nef_geometry::Aabb::cube(0.25, 0.75).unwrap_or_else(|e| panic!("{e}"));
        for v in &mut scene.views {
            let (w, h) = (v.camera.width(), v.camera.height());
            let data = (0..w * h)
                .map(|p| {
                    let ray = v.camera.ray(p % w, p / w);
                    f32::from(u8::from(cube.intersect(&ray).is_some()))
                })
                .collect();
            v.alpha = Some(nef_data::EdgeMap::new(w, h, data).unwrap_or_else(|e| panic!("{e}")));
        }
        scene
    }

    /// With masks, points that the views seeing them do not show as edges go (the centres of
    /// the solid cube's faces, where the wire cube draws nothing); the edges stay.
    #[test]
    fn the_visible_share_test_drops_points_no_seeing_view_shows() {
        let scene = masked_cube_scene();
        let edges: Vec<Point3<f64>> = wire_cube_points().into_iter().step_by(61).collect();
        let faces: Vec<Point3<f64>> = (0..3)
            .flat_map(|a| {
                [0.25, 0.75].map(move |c| {
                    let mut p = Point3::new(0.5, 0.5, 0.5);
                    p[a] = c;
                    p
                })
            })
            .collect();
        let only_share = SilhouetteFilter {
            min_spread: 0.0,
            min_inner_fraction: 0.0,
            ..SilhouetteFilter::default()
        };
        assert!(only_share.uses_masks());
        let mut cloud = PointCloud::new([edges.clone(), faces.clone()].concat());
        assert_eq!(only_share.apply(&scene, &mut cloud), faces.len());
        assert_eq!(cloud.points, edges);
        // Turned off, it keeps them.
        let off = SilhouetteFilter {
            min_visible_share: 0.0,
            ..only_share
        };
        assert!(!off.uses_masks());
        let mut cloud = PointCloud::new([edges.clone(), faces].concat());
        assert_eq!(off.apply(&scene, &mut cloud), 0);
    }

    #[test]
    fn unseen_points_alone_go_and_unseen_runs_stay() {
        let scene = masked_cube_scene();
        // The cube's edges, points 0.005 apart; inside the cube, where no view sees, a run
        // 0.005 apart (a concave edge the hull hides) and seven lone points 0.05 apart (the
        // haze a field leaves inside an object).
        let edges: Vec<Point3<f64>> = wire_cube_points().into_iter().step_by(4).collect();
        let run: Vec<Point3<f64>> = (0..40)
            .map(|k| Point3::new(0.4 + 0.005 * f64::from(k), 0.45, 0.5))
            .collect();
        let alone: Vec<Point3<f64>> = (0..7)
            .map(|k| Point3::new(0.35 + 0.05 * f64::from(k), 0.6, 0.4))
            .collect();
        let filter = SilhouetteFilter {
            min_spread: 0.0,
            min_inner_fraction: 0.0,
            ..SilhouetteFilter::default()
        };
        let all = [edges.clone(), run.clone(), alone].concat();
        let mut cloud = PointCloud::new(all.clone());
        assert_eq!(filter.apply(&scene, &mut cloud), 7);
        assert_eq!(cloud.points, [edges, run].concat());
        // Without the count, unseen points all stay.
        let keep_unseen = SilhouetteFilter {
            min_unseen_neighbours: 0,
            ..filter
        };
        let mut cloud = PointCloud::new(all);
        assert_eq!(keep_unseen.apply(&scene, &mut cloud), 0);
    }

    #[test]
    fn neighbour_counts_match_a_brute_force_count() {
        let mut rng = rand_pcg::Pcg32::new(3, 7);
        use rand::Rng;
        let pts: Vec<Point3<f64>> = (0..400)
            .map(|_| {
                Point3::new(
                    rng.random(),
                    rng.random::<f64>() * 0.2,
                    rng.random::<f64>() * 0.1,
                )
            })
            .collect();
        for r in [0.01, 0.05, 0.2] {
            let fast = neighbour_counts(&pts, r);
            for (i, p) in pts.iter().enumerate() {
                let slow = pts
                    .iter()
                    .enumerate()
                    .filter(|&(j, q)| j != i && (q - p).norm_squared() < r * r)
                    .count();
                assert_eq!(fast[i], slow, "r {r} point {i}");
            }
        }
    }

    #[test]
    fn silhouette_like_hits_have_a_flat_spread_and_edges_a_broad_one() {
        let mut scene = wire_cube_scene(40, 48).unwrap();
        let settings = SilhouetteFilter::default().edge_maps();
        // The cube's edges are edges in every view: broad spread.
        let on: Vec<Point3<f64>> = wire_cube_points().into_iter().step_by(97).collect();
        for s in edge_view_stats(&scene, &on, &settings, 0) {
            assert!(s.hits() * 10 > s.seen * 9, "{s:?}");
            assert!(s.spread[0] > 0.1 && s.hits() > 30, "{s:?}");
        }
        // The filter keeps them all.
        let mut cloud = PointCloud::new(on.clone());
        assert_eq!(SilhouetteFilter::default().apply(&scene, &mut cloud), 0);
        // Now every pixel is an edge, but only in the views looking across z (as a face
        // with normal z shows a silhouette only there): a flat spread.
        let centre = Point3::new(0.5, 0.5, 0.5);
        let mut equatorial = 0;
        for v in &mut scene.views {
            let d = (centre - v.camera.pose.center()).normalize();
            let on_band = d.z.abs() < 0.2;
            equatorial += usize::from(on_band);
            let value = if on_band { 1.0 } else { 0.0 };
            v.edge.data.iter_mut().for_each(|x| *x = value);
        }
        assert!(equatorial >= 3);
        for s in edge_view_stats(&scene, &[centre], &settings, 0) {
            assert_eq!(s.hits(), equatorial);
            assert!(s.spread[0] < 0.05 && s.spread[1] > 0.3, "{s:?}");
        }
        // The filter drops such a point.
        let mut cloud = PointCloud::new(vec![centre]);
        assert_eq!(SilhouetteFilter::default().apply(&scene, &mut cloud), 1);
        assert!(cloud.is_empty());
        // Points nobody sees as an edge get no hits.
        let far = Point3::new(50.0, 50.0, 50.0);
        let s = edge_view_stats(&scene, &[far], &settings, 0)[0];
        assert_eq!((s.hits(), s.spread), (0, [0.0; 3]));
    }
}
