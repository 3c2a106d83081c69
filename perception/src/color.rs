//! Colour statistics in a shading-robust space.
//!
//! Matching uses normalised rg chromaticity, `(r, g) / (r + g + b)`: diffuse shading scales all
//! three channels by the same factor, which cancels. Very dark pixels (where the ratio is mostly
//! noise) are left out of the statistics. HSV hue and saturation are reported as well, for people.

/// Pixels darker than this (r + g + b, 0–765) are left out of chromaticity statistics.
pub const MIN_INTENSITY_SUM: u32 = 30;

/// rg chromaticity of an rgb colour (0–255 channels); `None` for a (near-)black colour.
#[inline]
pub fn chromaticity(rgb: [u8; 3]) -> Option<[f32; 2]> {
    let s = u32::from(rgb[0]) + u32::from(rgb[1]) + u32::from(rgb[2]);
    (s >= MIN_INTENSITY_SUM).then(|| {
        let inv = 1.0 / s as f32;
        [f32::from(rgb[0]) * inv, f32::from(rgb[1]) * inv]
    })
}

/// HSV of an rgb colour: hue in radians [0, 2π), saturation and value in [0, 1].
pub fn rgb_to_hsv(rgb: [u8; 3]) -> [f32; 3] {
    let [r, g, b] = rgb.map(|c| f32::from(c) / 255.0);
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let d = max - min;
    let hue_sixths = if d <= 0.0 {
        0.0
    } else if max == r {
        ((g - b) / d).rem_euclid(6.0)
    } else if max == g {
        (b - r) / d + 2.0
    } else {
        (r - g) / d + 4.0
    };
    let s = if max > 0.0 { d / max } else { 0.0 };
    [hue_sixths * std::f32::consts::PI / 3.0, s, max]
}

/// Colour statistics of a set of points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColorStats {
    /// Mean rg chromaticity.
    pub mean_chromaticity: [f32; 2],
    /// Standard deviation of the chromaticity (per component).
    pub std_chromaticity: [f32; 2],
    /// Circular mean hue, radians; meaningful when `mean_saturation` is not tiny.
    pub mean_hue_rad: f32,
    /// Mean HSV saturation, 0–1.
    pub mean_saturation: f32,
    /// Mean HSV value, 0–1 (depends on shading; not used for matching).
    pub mean_value: f32,
    /// Points that entered the chromaticity statistics (not too dark).
    pub count: usize,
    /// Mean colour of all the points, each channel 0–1 (as the cloud stores it).
    pub mean_rgb: [f32; 3],
}

impl ColorStats {
    /// Statistics of the colours `rgb` (the iterator's items).
    pub fn from_colors(rgb: impl IntoIterator<Item = [u8; 3]>) -> Self {
        let (mut s, mut s2) = ([0.0f64; 2], [0.0f64; 2]);
        let (mut hs, mut hc, mut sat, mut val) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        let mut n = 0usize;
        let mut all = 0usize;
        let mut rgb_sum = [0.0f64; 3];
        for c in rgb {
            for k in 0..3 {
                rgb_sum[k] += f64::from(c[k]);
            }
            let hsv = rgb_to_hsv(c);
            val += f64::from(hsv[2]);
            all += 1;
            if let Some(ch) = chromaticity(c) {
                for k in 0..2 {
                    s[k] += f64::from(ch[k]);
                    s2[k] += f64::from(ch[k]) * f64::from(ch[k]);
                }
                hs += f64::from(hsv[1]) * f64::from(hsv[0]).sin();
                hc += f64::from(hsv[1]) * f64::from(hsv[0]).cos();
                sat += f64::from(hsv[1]);
                n += 1;
            }
        }
        let nf = n.max(1) as f64;
        let mean = [s[0] / nf, s[1] / nf];
        Self {
            mean_chromaticity: [mean[0] as f32, mean[1] as f32],
            std_chromaticity: std::array::from_fn(|k| {
                (s2[k] / nf - mean[k] * mean[k]).max(0.0).sqrt() as f32
            }),
            mean_hue_rad: hs.atan2(hc).rem_euclid(std::f64::consts::TAU) as f32,
            mean_saturation: (sat / nf) as f32,
            mean_value: (val / all.max(1) as f64) as f32,
            count: n,
            mean_rgb: rgb_sum.map(|v| (v / 255.0 / all.max(1) as f64) as f32),
        }
    }

    /// Chromaticity distance to a reference colour (0–255 channels); infinite when there were no
    /// usable pixels or the reference is black.
    pub fn distance_to(&self, rgb: [u8; 3]) -> f32 {
        match (self.count, chromaticity(rgb)) {
            (0, _) | (_, None) => f32::INFINITY,
            (_, Some(c)) => {
                let d0 = self.mean_chromaticity[0] - c[0];
                let d1 = self.mean_chromaticity[1] - c[1];
                (d0 * d0 + d1 * d1).sqrt()
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chromaticity_ignores_shading() {
        let base = [200u8, 60, 30];
        let dark = base.map(|c| (f32::from(c) * 0.4) as u8);
        let stats = ColorStats::from_colors([dark, base]);
        assert!(stats.distance_to(base) < 0.01);
        assert!(stats.distance_to([30, 60, 200]) > 0.3);
        assert!(chromaticity([3, 3, 3]).is_none());
        let mean = ColorStats::from_colors([[255, 0, 51], [0, 0, 51]]).mean_rgb;
        assert!((mean[0] - 0.5).abs() < 1e-6 && mean[1] == 0.0 && (mean[2] - 0.2).abs() < 1e-6);
    }

    #[test]
    fn hsv_of_primaries() {
        let [h, s, v] = rgb_to_hsv([0, 255, 0]);
        assert!((h - 2.0 * std::f32::consts::PI / 3.0).abs() < 1e-5 && s == 1.0 && v == 1.0);
        assert_eq!(rgb_to_hsv([128, 128, 128])[1], 0.0);
        assert!((rgb_to_hsv([255, 0, 64])[0] - (2.0 * std::f32::consts::PI - 0.26)).abs() < 0.01);
    }
}
