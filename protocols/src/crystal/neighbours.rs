//! Neighbour lists of points in the plane, on a cell grid (the bonds of ψ6 and of the centre
//! finder's de-duplication).

/// Neighbour lists: for each point, the indices of the points within `cutoff` (any unit).
pub fn neighbours(points: &[[f64; 2]], cutoff: f64) -> Vec<Vec<usize>> {
    let n = points.len();
    let mut out = vec![Vec::new(); n];
    if n == 0 || cutoff.is_nan() || cutoff <= 0.0 {
        return out;
    }
    // Cell grid of side `cutoff`: neighbours lie in the 3×3 block.
    let (mut x0, mut y0) = (f64::INFINITY, f64::INFINITY);
    let (mut x1, mut y1) = (f64::NEG_INFINITY, f64::NEG_INFINITY);
    for p in points {
        x0 = x0.min(p[0]);
        y0 = y0.min(p[1]);
        x1 = x1.max(p[0]);
        y1 = y1.max(p[1]);
    }
    let nx = (((x1 - x0) / cutoff).floor() as usize + 1).min(1 << 14);
    let ny = (((y1 - y0) / cutoff).floor() as usize + 1).min(1 << 14);
    let cell = |p: &[f64; 2]| {
        let cx = (((p[0] - x0) / cutoff) as usize).min(nx - 1);
        let cy = (((p[1] - y0) / cutoff) as usize).min(ny - 1);
        (cx, cy)
    };
    let mut heads = vec![usize::MAX; nx * ny];
    let mut next = vec![usize::MAX; n];
    for (i, p) in points.iter().enumerate() {
        let (cx, cy) = cell(p);
        next[i] = heads[cy * nx + cx];
        heads[cy * nx + cx] = i;
    }
    let c2 = cutoff * cutoff;
    for (i, p) in points.iter().enumerate() {
        let (cx, cy) = cell(p);
        for yy in cy.saturating_sub(1)..=(cy + 1).min(ny - 1) {
            for xx in cx.saturating_sub(1)..=(cx + 1).min(nx - 1) {
                let mut j = heads[yy * nx + xx];
                while j != usize::MAX {
                    if j != i {
                        let (dx, dy) = (points[j][0] - p[0], points[j][1] - p[1]);
                        if dx * dx + dy * dy < c2 {
                            out[i].push(j);
                        }
                    }
                    j = next[j];
                }
            }
        }
        out[i].sort_unstable();
    }
    out
}
