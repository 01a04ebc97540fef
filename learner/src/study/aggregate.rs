//! Statistics across seeds: per-episode mean with a one-standard-deviation band, moving
//! averages, cumulative sums, medians.

/// A mean curve with a band of one standard deviation across seeds.
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    /// Mean across seeds at each x.
    pub mean: Vec<f64>,
    /// Mean minus one (population) standard deviation.
    pub lo: Vec<f64>,
    /// Mean plus one standard deviation.
    pub hi: Vec<f64>,
    /// Curves averaged.
    pub seeds: usize,
}

impl Band {
    /// Averages `curves` point by point, over the length of the shortest one.
    pub fn across(curves: &[Vec<f64>]) -> Self {
        let len = curves.iter().map(Vec::len).min().unwrap_or(0);
        let n = curves.len() as f64;
        let (mut mean, mut lo, mut hi) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..len {
            let m = curves.iter().map(|c| c[i]).sum::<f64>() / n;
            let var = curves.iter().map(|c| (c[i] - m).powi(2)).sum::<f64>() / n;
            mean.push(m);
            lo.push(m - var.sqrt());
            hi.push(m + var.sqrt());
        }
        Self {
            mean,
            lo,
            hi,
            seeds: curves.len(),
        }
    }

    /// The smallest and largest value of the band, for axis ranges.
    pub fn extent(&self) -> (f64, f64) {
        let lo = self.lo.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = self.hi.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        (lo, hi)
    }
}

/// Trailing moving average over `window` points (fewer at the start).
pub fn moving_average(v: &[f64], window: usize) -> Vec<f64> {
    let window = window.max(1);
    let mut out = Vec::with_capacity(v.len());
    let mut sum = 0.0;
    for (i, x) in v.iter().enumerate() {
        sum += x;
        if i >= window {
            sum -= v[i - window];
        }
        out.push(sum / (i + 1).min(window) as f64);
    }
    out
}

/// Running sum.
pub fn cumulative(v: &[f64]) -> Vec<f64> {
    v.iter()
        .scan(0.0, |acc, x| {
            *acc += x;
            Some(*acc)
        })
        .collect()
}

/// Median of `v` (None when empty).
pub fn median(v: &[f64]) -> Option<f64> {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return None;
    }
    s.sort_by(f64::total_cmp);
    let n = s.len();
    Some(if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    })
}

/// Mean and population standard deviation of `v` (None when empty).
pub fn mean_std(v: &[f64]) -> Option<(f64, f64)> {
    if v.is_empty() {
        return None;
    }
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
    Some((m, var.sqrt()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn band_is_mean_and_std_over_the_shortest_curve() {
        let b = Band::across(&[vec![1.0, 2.0, 9.0], vec![3.0, 6.0]]);
        assert_eq!(b.mean, vec![2.0, 4.0]);
        assert_eq!(b.lo, vec![1.0, 2.0]);
        assert_eq!(b.hi, vec![3.0, 6.0]);
        assert_eq!(b.extent(), (1.0, 6.0));
    }

    #[test]
    fn moving_average_cumulative_and_median() {
        assert_eq!(
            moving_average(&[2.0, 4.0, 6.0, 8.0], 2),
            vec![2.0, 3.0, 5.0, 7.0]
        );
        assert_eq!(cumulative(&[1.0, 2.0, 3.0]), vec![1.0, 3.0, 6.0]);
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(&[]), None);
        assert_eq!(mean_std(&[1.0, 3.0]), Some((2.0, 1.0)));
    }
}
