//! Renders frames of the simple source and prints the time per frame; with `--ppm DIR` it
//! also writes color (`.ppm`) and depth (`.pgm`, 16-bit) images for a look by eye.
//!
//! `cargo run --release -p sensors --example simple_render -- [FRAMES] [--ppm DIR] [--every N]`

use std::io::Write;
use std::time::Instant;

use sensors::{FrameSource, SimpleConfig, SimpleSource};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let frames: u64 = args.first().and_then(|a| a.parse().ok()).unwrap_or(100);
    let flag = |name: &str| args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned();
    let dir = flag("--ppm");
    let every: u64 = flag("--every").and_then(|v| v.parse().ok()).unwrap_or(1).max(1);

    let t0 = Instant::now();
    let mut src = SimpleSource::new(SimpleConfig::default())?;
    let setup_ms = t0.elapsed().as_secs_f64() * 1e3;
    let l = src.layout();
    let (mut color, mut depth) = (vec![0u8; l.color_len()], vec![0u8; l.depth_len()]);
    let mut render_s = 0.0;
    for i in 0..frames {
        let t = Instant::now();
        src.next_into(&mut color, &mut depth)?;
        render_s += t.elapsed().as_secs_f64();
        if let Some(dir) = &dir
            && i % every == 0
        {
            let mut f = std::fs::File::create(format!("{dir}/color_{i:05}.ppm"))?;
            write!(f, "P6\n{} {}\n255\n", l.width_px, l.height_px)?;
            f.write_all(&color)?;
            let mut f = std::fs::File::create(format!("{dir}/depth_{i:05}.pgm"))?;
            write!(f, "P5\n{} {}\n65535\n", l.width_px, l.height_px)?;
            // PGM wants big-endian samples.
            let be: Vec<u8> = depth.chunks_exact(2).flat_map(|c| [c[1], c[0]]).collect();
            f.write_all(&be)?;
        }
    }
    println!(
        "simple source {}x{}: setup {setup_ms:.1} ms, render {:.2} ms/frame over {frames} frames",
        l.width_px,
        l.height_px,
        render_s * 1e3 / frames.max(1) as f64
    );
    Ok(())
}
