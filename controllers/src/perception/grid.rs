//! Grid labelling from the observed layout: each detected dot of a
//! projected `rows × cols` grid given its (row, column) from its image
//! neighbours alone — no camera model, no projector model, no pose — as a
//! calibration must before any of those is known.
//!
//! # Method
//! The image of a grid cast on a smooth surface is a lattice that bends
//! slowly (perspective, lens distortion, the surface's tilt), so the step
//! to a neighbour is nearly the step its own neighbour took. Starting from
//! the dot nearest the detections' median, with the two lattice steps
//! taken from its nearest neighbours (the column step the one nearest the
//! image's +x, the row step the one nearest +y: the projector is mounted
//! beside the camera with its rows along the image rows, within ±40°), the
//! labelling grows breadth-first: from a labelled dot, each of the four
//! grid neighbours is predicted one local step away and taken when a
//! detection lies within [`GridConfig::tolerance`] of a step of the
//! prediction, its own local steps updated from the step just made.
//!
//! The absolute indices come from the grid's boundary: the labelled block
//! must span exactly `rows × cols`. A grid cut by the image's or the
//! board's edge, two detections claiming one label, or one detection
//! reached under two labels is refused ([`PerceptionError::GridNotFound`]),
//! never guessed. Detections the walk never reaches (spurious blobs) are
//! left unlabelled.

use std::collections::{HashMap, VecDeque};

use nalgebra::{Point2, Vector2};

use super::PerceptionError;

/// Labelling parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridConfig {
    /// A neighbour is accepted within this fraction of the local step from
    /// its prediction.
    pub tolerance: f64,
}

impl Default for GridConfig {
    /// 0.3 of a step.
    fn default() -> Self {
        Self { tolerance: 0.3 }
    }
}

/// One labelled grid position.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GridLabel {
    /// Grid row, 0 at the top.
    pub row: u16,
    /// Grid column, 0 at the left.
    pub col: u16,
}

/// Labels `points` (detections of a `rows × cols` grid, pixels) by the
/// grid's layout; `None` for a detection not on the grid.
///
/// # Errors
/// [`PerceptionError::NonFinite`] for a NaN or infinite point;
/// [`PerceptionError::TooFewPoints`] with fewer than four points or a
/// grid smaller than 2 × 2; [`PerceptionError::InvalidParameter`] for a
/// tolerance outside (0, 0.5); [`PerceptionError::GridNotFound`] when the
/// lattice cannot be started, the labelled block does not span the grid,
/// or a label is claimed twice.
pub fn label_grid(
    points: &[Point2<f64>],
    rows: u16,
    cols: u16,
    config: &GridConfig,
) -> Result<Vec<Option<GridLabel>>, PerceptionError> {
    const STAGE: &str = "grid labelling";
    if !(config.tolerance > 0.0 && config.tolerance < 0.5) {
        return Err(PerceptionError::InvalidParameter {
            what: "grid tolerance",
            reason: "must lie in (0, 0.5)",
        });
    }
    if rows < 2 || cols < 2 || points.len() < 4 {
        return Err(PerceptionError::TooFewPoints {
            stage: STAGE,
            got: points.len(),
            needed: usize::from(rows.max(2)) * usize::from(cols.max(2)),
        });
    }
    if !points.iter().all(|p| p.x.is_finite() && p.y.is_finite()) {
        return Err(PerceptionError::NonFinite { what: "grid point" });
    }
    let not_found = |reason: String| PerceptionError::GridNotFound { reason };
    let nearest = |q: Point2<f64>, except: usize| -> Option<(usize, f64)> {
        points
            .iter()
            .enumerate()
            .filter(|&(i, _)| i != except)
            .map(|(i, p)| (i, (p - q).norm()))
            .min_by(|a, b| a.1.total_cmp(&b.1))
    };
    // The seed: the detection nearest the median position.
    let median = |f: fn(&Point2<f64>) -> f64| {
        let mut v: Vec<f64> = points.iter().map(f).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let centre = Point2::new(median(|p| p.x), median(|p| p.y));
    let (seed, _) = nearest(centre, usize::MAX).ok_or_else(|| not_found("no points".into()))?;
    // Its lattice steps: the nearest neighbours about one step away; the
    // column step is the one within ±40° of +x (or −x, negated), the row
    // step within ±40° of +y.
    let mut near: Vec<(f64, Vector2<f64>)> = points
        .iter()
        .enumerate()
        .filter(|&(i, _)| i != seed)
        .map(|(_, p)| {
            let d = p - points[seed];
            (d.norm(), d)
        })
        .collect();
    near.sort_by(|a, b| a.0.total_cmp(&b.0));
    // The lattice step's scale: the median nearest-neighbour distance (a
    // spurious blob beside the seed does not set it).
    let mut nn: Vec<f64> = (0..points.len())
        .filter_map(|i| nearest(points[i], i).map(|n| n.1))
        .collect();
    nn.sort_by(f64::total_cmp);
    let d0 = nn.get(nn.len() / 2).copied().unwrap_or(0.0);
    if d0 <= 0.0 {
        return Err(not_found("coincident detections".into()));
    }
    let cos40 = 40f64.to_radians().cos();
    let step_along = |axis: Vector2<f64>| {
        near.iter()
            .filter(|n| n.0 > 0.7 * d0 && n.0 < 1.3 * d0)
            .find_map(|n| {
                let c = n.1.dot(&axis) / n.0;
                if c > cos40 {
                    Some(n.1)
                } else if c < -cos40 {
                    Some(-n.1)
                } else {
                    None
                }
            })
    };
    let (Some(col_step), Some(row_step)) = (step_along(Vector2::x()), step_along(Vector2::y()))
    else {
        return Err(not_found(
            "no lattice steps along the image axes at the centre".into(),
        ));
    };
    // Breadth-first growth in relative indices (row, col).
    let mut label: Vec<Option<(i32, i32)>> = vec![None; points.len()];
    let mut owner: HashMap<(i32, i32), usize> = HashMap::new();
    let mut queue = VecDeque::new();
    label[seed] = Some((0, 0));
    owner.insert((0, 0), seed);
    queue.push_back((seed, row_step, col_step));
    while let Some((i, rs, cs)) = queue.pop_front() {
        let Some((r, c)) = label[i] else { continue };
        for (dr, dc) in [(0, 1), (0, -1), (1, 0), (-1, 0)] {
            let step = if dc == 0 {
                rs * f64::from(dr)
            } else {
                cs * f64::from(dc)
            };
            let predicted = points[i] + step;
            let Some((j, dist)) = nearest(predicted, i) else {
                continue;
            };
            if dist > config.tolerance * step.norm() {
                continue;
            }
            let want = (r + dr, c + dc);
            match (label[j], owner.get(&want)) {
                (Some(have), _) if have != want => {
                    return Err(not_found(format!(
                        "detection at ({:.1}, {:.1}) px reached as ({}, {}) and ({}, {})",
                        points[j].x, points[j].y, have.0, have.1, want.0, want.1
                    )));
                }
                (Some(_), _) => {}
                (None, Some(&other)) if other != j => {
                    return Err(not_found(format!(
                        "two detections claim grid position ({}, {})",
                        want.0, want.1
                    )));
                }
                (None, _) => {
                    label[j] = Some(want);
                    owner.insert(want, j);
                    let made = points[j] - points[i];
                    let (rs2, cs2) = if dc == 0 {
                        (made * f64::from(dr), cs)
                    } else {
                        (rs, made * f64::from(dc))
                    };
                    queue.push_back((j, rs2, cs2));
                }
            }
        }
    }
    let (mut r0, mut r1, mut c0, mut c1) = (i32::MAX, i32::MIN, i32::MAX, i32::MIN);
    for &(r, c) in owner.keys() {
        (r0, r1, c0, c1) = (r0.min(r), r1.max(r), c0.min(c), c1.max(c));
    }
    if r1 - r0 + 1 != i32::from(rows) || c1 - c0 + 1 != i32::from(cols) {
        return Err(not_found(format!(
            "the labelled block spans {} × {}, the grid is {rows} × {cols} (a cut or merged grid)",
            r1 - r0 + 1,
            c1 - c0 + 1
        )));
    }
    Ok(label
        .into_iter()
        .map(|l| {
            l.and_then(|(r, c)| {
                Some(GridLabel {
                    row: u16::try_from(r - r0).ok()?,
                    col: u16::try_from(c - c0).ok()?,
                })
            })
        })
        .collect())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;

    /// A 15 × 15 grid under a mild projective warp (a tilted board seen
    /// obliquely), rotated by `angle`, with the dots listed in a scrambled
    /// order.
    fn warped(angle: f64, skip: &[(u16, u16)]) -> (Vec<Point2<f64>>, Vec<(u16, u16)>) {
        let (s, c) = angle.sin_cos();
        let mut pts = Vec::new();
        let mut truth = Vec::new();
        for r in 0..15u16 {
            for col in 0..15u16 {
                if skip.contains(&(r, col)) {
                    continue;
                }
                let (x, y) = (f64::from(col) - 7.0, f64::from(r) - 7.0);
                let w = 1.0 + 0.02 * x + 0.015 * y;
                let (u, v) = (30.0 * x / w, 28.0 * y / w);
                pts.push(Point2::new(640.0 + c * u - s * v, 480.0 + s * u + c * v));
                truth.push((r, col));
            }
        }
        // Scramble deterministically.
        let n = pts.len();
        let order: Vec<usize> = (0..n).map(|i| (i * 97) % n).collect();
        (
            order.iter().map(|&i| pts[i]).collect(),
            order.iter().map(|&i| truth[i]).collect(),
        )
    }

    #[test]
    fn labels_a_warped_rotated_grid_and_ignores_spurious_blobs() {
        for angle in [0.0, 0.3, -0.5] {
            let (mut pts, truth) = warped(angle, &[(3, 4), (10, 10), (7, 8)]);
            // Spurious blobs between dots.
            pts.push(Point2::new(655.0, 495.0));
            pts.push(Point2::new(1200.0, 50.0));
            let labels = label_grid(&pts, 15, 15, &GridConfig::default()).unwrap();
            for (i, t) in truth.iter().enumerate() {
                let l = labels[i].unwrap();
                assert_eq!((l.row, l.col), *t, "angle {angle}");
            }
            assert!(labels[truth.len()..].iter().all(Option::is_none));
        }
    }

    #[test]
    fn a_cut_grid_or_bad_input_is_refused() {
        // The whole first column missing: the block spans 15 × 14.
        let skip: Vec<(u16, u16)> = (0..15).map(|r| (r, 0)).collect();
        let (pts, _) = warped(0.1, &skip);
        let e = label_grid(&pts, 15, 15, &GridConfig::default()).unwrap_err();
        assert!(matches!(e, PerceptionError::GridNotFound { .. }), "{e}");
        let (mut pts, _) = warped(0.0, &[]);
        pts[5].x = f64::NAN;
        assert!(matches!(
            label_grid(&pts, 15, 15, &GridConfig::default()),
            Err(PerceptionError::NonFinite { .. })
        ));
        assert!(matches!(
            label_grid(&pts[..3], 15, 15, &GridConfig::default()),
            Err(PerceptionError::TooFewPoints { .. })
        ));
        let bad = GridConfig {
            tolerance: f64::NAN,
        };
        assert!(label_grid(&pts, 15, 15, &bad).is_err());
        // A grid turned 45°: no step along the image axes.
        let (pts, _) = warped(core::f64::consts::FRAC_PI_4, &[]);
        assert!(label_grid(&pts, 15, 15, &GridConfig::default()).is_err());
    }
}
