//! Assignment of clusters to object models: the Hungarian algorithm (optimal, O(n³)) on a cost
//! matrix where forbidden pairs (failed colour/size gates) have infinite cost.

/// Solves the rectangular assignment problem: `cost[i][j]` is the cost of giving row `i`
/// (a cluster) column `j` (a model); non-finite entries are forbidden. Returns, per row, its
/// column or `None`. The total cost of the finite pairs is minimal among assignments that make
/// the largest possible number of finite pairs.
pub fn hungarian(cost: &[Vec<f64>]) -> Vec<Option<usize>> {
    let rows = cost.len();
    let cols = cost.iter().map(Vec::len).max().unwrap_or(0);
    if rows == 0 || cols == 0 {
        return vec![None; rows];
    }
    // Square matrix with a big penalty for forbidden/padded cells, so finite pairs win.
    let finite_max = cost
        .iter()
        .flatten()
        .filter(|c| c.is_finite())
        .fold(0.0f64, |a, &c| a.max(c.abs()));
    let big = (finite_max + 1.0) * (rows.max(cols) as f64 + 1.0) * 4.0;
    let n = rows.max(cols);
    let at = |i: usize, j: usize| -> f64 {
        if i < rows && j < cost[i].len() && cost[i][j].is_finite() {
            cost[i][j]
        } else {
            big
        }
    };
    // Classic potentials formulation (1-based, column 0 is a sentinel).
    let mut u = vec![0.0; n + 1];
    let mut v = vec![0.0; n + 1];
    let mut p = vec![0usize; n + 1];
    let mut way = vec![0usize; n + 1];
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0;
        let mut minv = vec![f64::INFINITY; n + 1];
        let mut used = vec![false; n + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = f64::INFINITY;
            let mut j1 = 0;
            for j in 1..=n {
                if !used[j] {
                    let cur = at(i0 - 1, j - 1) - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=n {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut out = vec![None; rows];
    for (j, &i) in p.iter().enumerate().skip(1) {
        if i >= 1 && i <= rows && j <= cols {
            let (r, c) = (i - 1, j - 1);
            if c < cost[r].len() && cost[r][c].is_finite() {
                out[r] = Some(c);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute(cost: &[Vec<f64>]) -> f64 {
        // Minimum over permutations of columns for a square matrix.
        fn rec(cost: &[Vec<f64>], row: usize, used: &mut Vec<bool>) -> f64 {
            if row == cost.len() {
                return 0.0;
            }
            let mut best = f64::INFINITY;
            for j in 0..cost[row].len() {
                if !used[j] {
                    used[j] = true;
                    best = best.min(cost[row][j] + rec(cost, row + 1, used));
                    used[j] = false;
                }
            }
            best
        }
        rec(cost, 0, &mut vec![false; cost[0].len()])
    }

    #[test]
    fn optimal_on_random_square_matrices() {
        let mut rng = crate::util::Rng::new(4);
        for _ in 0..50 {
            let n = 1 + rng.below(6);
            let cost: Vec<Vec<f64>> = (0..n)
                .map(|_| (0..n).map(|_| rng.uniform()).collect())
                .collect();
            let a = hungarian(&cost);
            let total: f64 = a.iter().enumerate().map(|(i, j)| cost[i][j.unwrap()]).sum();
            assert!((total - brute(&cost)).abs() < 1e-9);
        }
    }

    #[test]
    fn greedy_would_be_wrong_and_forbidden_pairs_stay_unmatched() {
        // Greedy takes (0,0)=1 then (1,1)=10: 11; optimal is (0,1)+(1,0) = 2 + 2.
        let cost = vec![vec![1.0, 2.0], vec![2.0, 10.0]];
        assert_eq!(hungarian(&cost), vec![Some(1), Some(0)]);
        let inf = f64::INFINITY;
        // Row 1 can only take column 0, which row 0 prefers: row 0 moves to column 1.
        let cost = vec![vec![1.0, 5.0], vec![2.0, inf], vec![inf, inf]];
        assert_eq!(hungarian(&cost), vec![Some(1), Some(0), None]);
        // More columns than rows.
        let cost = vec![vec![3.0, 1.0, 2.0]];
        assert_eq!(hungarian(&cost), vec![Some(1)]);
        assert_eq!(hungarian(&[]), Vec::<Option<usize>>::new());
    }
}
