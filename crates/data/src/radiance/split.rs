//! The RegNeRF protocol's train/test splits (google-research/regnerf `internal/datasets.py`,
//! as `shared/tools/nvs_eval.py` implements them).

/// DTU view ids of the train views, in RegNeRF's order: the first 3, 6 or 9 are used.
pub const DTU_TRAIN: [usize; 9] = [25, 22, 28, 40, 44, 48, 0, 8, 13];
/// DTU view ids RegNeRF excludes from the test set (pixelNeRF's split).
pub const DTU_EXCLUDE: [usize; 15] = [3, 4, 5, 6, 7, 16, 17, 18, 19, 20, 21, 36, 37, 38, 39];
/// DTU view ids of the test views: the 49 views less the train and excluded ones.
pub const DTU_TEST: [usize; 25] = [
    1, 2, 9, 10, 11, 12, 14, 15, 23, 24, 26, 27, 29, 30, 31, 32, 33, 34, 35, 41, 42, 43, 45, 46, 47,
];
/// Every `LLFF_HOLD`-th LLFF image (from 0) is a test view.
pub const LLFF_HOLD: usize = 8;

/// `numpy.linspace(start, stop, num)`, element for element as numpy computes it.
pub fn numpy_linspace(start: f64, stop: f64, num: usize) -> Vec<f64> {
    if num == 0 {
        return Vec::new();
    }
    if num == 1 {
        return vec![start];
    }
    let div = (num - 1) as f64;
    let delta = stop - start;
    let step = delta / div;
    let mut y: Vec<f64> = (0..num)
        .map(|k| {
            let k = k as f64;
            // numpy multiplies by the step, unless it is zero (then k / div * delta).
            let v = if step == 0.0 {
                k / div * delta
            } else {
                k * step
            };
            v + start
        })
        .collect();
    y[num - 1] = stop;
    y
}

/// The LLFF split of `n` images (dataset indices into the sorted image list): test = the
/// indices `i % 8 == 0`; train = `rest[round(x)]` for `x` in `linspace(0, len(rest) - 1,
/// n_train)` over the other indices, rounding half to even as Python does. With no other
/// index (`n <= 1`) the train list is empty.
pub fn llff_split(n: usize, n_train: usize) -> (Vec<usize>, Vec<usize>) {
    let test: Vec<usize> = (0..n).filter(|i| i % LLFF_HOLD == 0).collect();
    let rest: Vec<usize> = (0..n).filter(|i| i % LLFF_HOLD != 0).collect();
    if rest.is_empty() {
        return (Vec::new(), test);
    }
    let train = numpy_linspace(0.0, (rest.len() - 1) as f64, n_train)
        .into_iter()
        .map(|x| rest[(x.round_ties_even() as usize).min(rest.len() - 1)])
        .collect();
    (train, test)
}

/// The DTU split as view ids: train the first `n_train` (at most 9) of [`DTU_TRAIN`], test
/// [`DTU_TEST`].
pub fn dtu_split(n_train: usize) -> (Vec<usize>, Vec<usize>) {
    (
        DTU_TRAIN[..n_train.min(DTU_TRAIN.len())].to_vec(),
        DTU_TEST.to_vec(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linspace_is_numpys() {
        assert_eq!(numpy_linspace(0.0, 16.0, 3), vec![0.0, 8.0, 16.0]);
        // numpy's own values (k * step, not k / div * delta): 3 * 3.2 is 9.600000000000001.
        assert_eq!(
            numpy_linspace(0.0, 16.0, 6),
            vec![0.0, 3.2, 6.4, 9.600000000000001, 12.8, 16.0]
        );
        assert_eq!(numpy_linspace(2.0, 2.0, 3), vec![2.0; 3]);
        assert_eq!(numpy_linspace(5.0, 9.0, 1), vec![5.0]);
        assert!(numpy_linspace(0.0, 1.0, 0).is_empty());
        // 53 / 8 steps land on 26.5, which rounds to 26 (half to even).
        assert_eq!(numpy_linspace(0.0, 53.0, 9)[4], 26.5);
    }

    /// Expected values from `nvs_eval.py`'s `llff_split` (python3 + numpy 2.4).
    #[test]
    fn llff_split_matches_nvs_eval() {
        let t8 = vec![0, 8, 16];
        let t62: Vec<usize> = (0..8).map(|k| 8 * k).collect();
        let cases: [(usize, usize, Vec<usize>, Vec<usize>); 12] = [
            (20, 3, vec![1, 10, 19], t8.clone()),
            (20, 6, vec![1, 4, 7, 12, 15, 19], t8.clone()),
            (20, 9, vec![1, 3, 5, 7, 10, 12, 14, 17, 19], t8.clone()),
            (62, 3, vec![1, 30, 61], t62.clone()),
            (62, 6, vec![1, 13, 25, 37, 49, 61], t62.clone()),
            (62, 9, vec![1, 9, 15, 23, 30, 38, 46, 53, 61], t62),
            (17, 9, vec![1, 3, 4, 6, 7, 10, 12, 13, 15], t8.clone()),
            (
                34,
                9,
                vec![1, 5, 9, 12, 17, 21, 25, 28, 33],
                vec![0, 8, 16, 24, 32],
            ),
            (
                41,
                6,
                vec![1, 9, 17, 23, 31, 39],
                vec![0, 8, 16, 24, 32, 40],
            ),
            (8, 9, vec![1, 2, 3, 3, 4, 5, 5, 6, 7], vec![0]),
            (2, 3, vec![1, 1, 1], vec![0]),
            (
                120,
                6,
                vec![1, 25, 49, 71, 95, 119],
                (0..15).map(|k| 8 * k).collect(),
            ),
        ];
        for (n, k, train, test) in cases {
            assert_eq!(llff_split(n, k), (train, test), "n = {n}, n_train = {k}");
        }
        assert_eq!(llff_split(1, 3), (vec![], vec![0]));
        assert_eq!(llff_split(0, 3), (vec![], vec![]));
    }

    #[test]
    fn dtu_split_is_regnerfs() {
        assert_eq!(dtu_split(3), (vec![25, 22, 28], DTU_TEST.to_vec()));
        assert_eq!(dtu_split(9).0, DTU_TRAIN.to_vec());
        assert_eq!(dtu_split(20).0.len(), 9);
        // Train, test and excluded ids partition the 49 views.
        let mut all: Vec<usize> = DTU_TRAIN
            .iter()
            .chain(&DTU_TEST)
            .chain(&DTU_EXCLUDE)
            .copied()
            .collect();
        all.sort_unstable();
        assert_eq!(all, (0..49).collect::<Vec<_>>());
    }
}
