//! The colour camera's response under the field light model: what happens to the rendered
//! radiance between the lens and the shared-memory frame.
//!
//! - **Exposure and white balance** differ between runs (auto-exposure and auto white balance
//!   settle elsewhere on another day): a gain of ×0.75–1.3 and red/blue gains of ×0.9–1.1 per
//!   change run; the baseline keeps ×1. Within a run the exposure drifts by ±4 % over a
//!   ~20 s period, as auto-exposure follows the view.
//! - **Sensor noise**: shot noise (variance ∝ signal) plus read noise, σ² = 4 + 0.06 · value
//!   (digital numbers of 0–255), drawn per pixel and channel from a hash of (frame, pixel), so
//!   frames are reproducible.
//! - **JPEG**: the frame is encoded at quality 80 (4:2:0, as a compressed image topic would
//!   carry it) and decoded again: block artefacts and chroma smear at edges.

use super::config::RunSpec;
use crate::rng::{self, SplitMix64, mix64};

/// JPEG quality of the round trip.
pub const JPEG_QUALITY: u8 = 80;

/// The camera response of one run. See the module documentation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraResponse {
    /// Exposure gain of the run.
    pub gain: f32,
    /// Per-channel white-balance gains (green = 1).
    pub white_balance: [f32; 3],
    /// Read noise σ, digital numbers.
    pub read_noise_dn: f32,
    /// Shot noise: variance per digital number of signal.
    pub shot_noise: f32,
    /// Amplitude of the exposure drift within the run (fraction).
    pub drift: f32,
    /// Phase of the drift, radians.
    pub drift_phase: f32,
    /// JPEG quality of the round trip (0 = none).
    pub jpeg_quality: u8,
}

impl CameraResponse {
    /// The response of `run` of a site with seed `seed`.
    pub fn for_run(seed: u64, run: RunSpec) -> Self {
        let mut r = SplitMix64::new(rng::hash(&[seed, 0xca3e7a, u64::from(run.number())]));
        let mut uniform = |lo: f64, hi: f64| (lo + (hi - lo) * r.next_f64()) as f32;
        let (gain, white_balance) = match run {
            RunSpec::Baseline => (1.0, [1.0; 3]),
            RunSpec::Change(_) => (uniform(0.75, 1.3), [uniform(0.9, 1.1), 1.0, uniform(0.9, 1.1)]),
        };
        Self {
            gain,
            white_balance,
            read_noise_dn: 2.0,
            shot_noise: 0.06,
            drift: 0.04,
            drift_phase: uniform(0.0, std::f64::consts::TAU),
            jpeg_quality: JPEG_QUALITY,
        }
    }

    /// The exposure gain of frame `i` at `fps`.
    pub fn gain_at(&self, i: u64, fps: f64) -> f32 {
        let t = i as f64 / fps.max(1e-3);
        let period_s = 20.0;
        self.gain
            * (1.0 + self.drift * ((std::f64::consts::TAU * t / period_s) as f32 + self.drift_phase).sin())
    }

    /// Develops one rendered RGB8 frame in place: gains, noise (seeded by `key`), JPEG.
    /// A frame the JPEG codec refuses (it never should) keeps its noisy pixels and the
    /// error is returned.
    pub fn develop(
        &self,
        rgb: &mut [u8],
        width: u32,
        height: u32,
        gain: f32,
        key: u64,
    ) -> Result<(), String> {
        let g = self.white_balance.map(|w| w * gain);
        let read2 = self.read_noise_dn * self.read_noise_dn;
        for (i, px) in rgb.chunks_exact_mut(3).enumerate() {
            let h = mix64(key ^ (i as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15));
            for (c, v) in px.iter_mut().enumerate() {
                let x = f32::from(*v) * g[c];
                // Irwin–Hall of two 21-bit uniforms per channel, scaled to unit variance.
                let bits = h >> (c * 21);
                let s = (bits & 0x3ff) as f32 + ((bits >> 10) & 0x7ff) as f32 / 2.0;
                let gauss = (s / 1024.0 - 1.0) * 2.449_489_7;
                let sigma = (read2 + self.shot_noise * x).sqrt();
                *v = (x + sigma * gauss).round().clamp(0.0, 255.0) as u8;
            }
        }
        if self.jpeg_quality == 0 {
            return Ok(());
        }
        let (w, h) = (u16::try_from(width), u16::try_from(height));
        let (Ok(w), Ok(h)) = (w, h) else {
            return Err(format!("{width}x{height} is too large for JPEG"));
        };
        let mut encoded = Vec::with_capacity(rgb.len() / 8);
        jpeg_encoder::Encoder::new(&mut encoded, self.jpeg_quality)
            .encode(rgb, w, h, jpeg_encoder::ColorType::Rgb)
            .map_err(|e| format!("JPEG encoding failed: {e}"))?;
        use zune_jpeg::zune_core::colorspace::ColorSpace;
        use zune_jpeg::zune_core::options::DecoderOptions;
        let opts = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB);
        let mut d = zune_jpeg::JpegDecoder::new_with_options(std::io::Cursor::new(&encoded), opts);
        let decoded = d.decode().map_err(|e| format!("JPEG decoding failed: {e:?}"))?;
        if decoded.len() != rgb.len() {
            return Err(format!("JPEG gave {} bytes for {width}x{height} RGB", decoded.len()));
        }
        rgb.copy_from_slice(&decoded);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_differ_in_exposure_and_the_baseline_is_neutral() {
        let b = CameraResponse::for_run(5, RunSpec::Baseline);
        assert_eq!((b.gain, b.white_balance), (1.0, [1.0; 3]));
        let c1 = CameraResponse::for_run(5, RunSpec::Change(1));
        let c2 = CameraResponse::for_run(5, RunSpec::Change(2));
        assert_ne!(c1, c2);
        assert_eq!(c1, CameraResponse::for_run(5, RunSpec::Change(1)));
        assert!((0.75..=1.3).contains(&c1.gain));
        let drift: Vec<f32> = (0..600).map(|i| c1.gain_at(i, 30.0) / c1.gain).collect();
        assert!(drift.iter().all(|d| (0.95..=1.05).contains(d)));
        assert!(drift.iter().cloned().fold(0.0, f32::max) - drift.iter().cloned().fold(2.0, f32::min) > 0.02);
    }

    #[test]
    fn develop_adds_noise_of_the_stated_size_and_survives_jpeg() {
        let (w, h) = (64u32, 48u32);
        let flat = vec![128u8; (w * h * 3) as usize];
        let mut cam = CameraResponse::for_run(1, RunSpec::Baseline);
        cam.jpeg_quality = 0;
        let mut noisy = flat.clone();
        cam.develop(&mut noisy, w, h, 1.0, 7).unwrap();
        let n = noisy.len() as f64;
        let mean = noisy.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let var = noisy.iter().map(|&v| (f64::from(v) - mean).powi(2)).sum::<f64>() / n;
        let want = 4.0 + 0.06 * 128.0;
        assert!((mean - 128.0).abs() < 0.5, "{mean}");
        assert!((var - want).abs() < 0.25 * want, "variance {var}, expected ~{want}");
        let mut again = flat.clone();
        cam.develop(&mut again, w, h, 1.0, 7).unwrap();
        assert_eq!(noisy, again, "same key, same noise");
        // Through JPEG: still the same picture, on average, and not bit-exact.
        cam.jpeg_quality = JPEG_QUALITY;
        let mut jpeg = flat.clone();
        cam.develop(&mut jpeg, w, h, 1.0, 7).unwrap();
        let mean_j = jpeg.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        assert!((mean_j - 128.0).abs() < 1.5, "{mean_j}");
        assert_ne!(jpeg, noisy);
        // A gain of 1.2 brightens.
        let mut bright = flat;
        cam.develop(&mut bright, w, h, 1.2, 7).unwrap();
        let mean_b = bright.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        assert!((mean_b - 153.6).abs() < 2.0, "{mean_b}");
    }
}
