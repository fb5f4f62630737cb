//! `relume synth`: render a synthetic capture with analytic ground truth.

use super::*;

#[derive(Copy, Clone, ValueEnum)]
pub(super) enum SceneArg {
    Slippery,
    Bumps,
    Lambert,
}

#[derive(Copy, Clone, ValueEnum)]
pub(super) enum SynthFormat {
    Png,
    Png16,
    Jpeg,
    Exr,
}

#[derive(clap::Args)]
pub(super) struct SynthArgs {
    #[arg(long, value_enum)]
    scene: SceneArg,
    /// Width and height in texels.
    #[arg(long, default_value_t = 512)]
    size: u32,
    /// Number of training lights (default: the 40 of a once-subdivided icosahedron).
    #[arg(long)]
    lights: Option<usize>,
    /// Number of held-out lights, written with ground truth beside the capture.
    #[arg(long, default_value_t = 8)]
    held: usize,
    /// Also write an ambient (colour map) photo.
    #[arg(long)]
    ambient: bool,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Image format of the photos.
    #[arg(long, value_enum, default_value_t = SynthFormat::Png)]
    format: SynthFormat,
    /// JPEG quality.
    #[arg(long, default_value_t = 95)]
    quality: u8,
    #[arg(short, long)]
    output: PathBuf,
    /// Paint a glossy black sphere (highlight RTI) into every photo and write
    /// no .lp: `--sphere` alone places it in the bottom-right corner, or give
    /// X,Y,R in pixels. Repeat for more spheres.
    #[arg(long, num_args = 0..=1, default_missing_value = "default")]
    sphere: Vec<String>,
    /// With --sphere: highlight strength (above 1 the highlight clips).
    #[arg(long, default_value_t = 1.0)]
    sphere_gloss: f32,
    /// With --sphere: write the true lights.lp anyway.
    #[arg(long)]
    keep_lp: bool,
}

pub(super) fn synth(a: SynthArgs) -> Result<()> {
    use relume::synth::{ImageFormat, Scene, SynthOptions};
    let opts = SynthOptions {
        scene: match a.scene {
            SceneArg::Slippery => Scene::Slippery,
            SceneArg::Bumps => Scene::Bumps,
            SceneArg::Lambert => Scene::Lambert,
        },
        size: a.size,
        lights: a.lights,
        held: a.held,
        ambient: a.ambient,
        seed: a.seed,
        format: match a.format {
            SynthFormat::Png => ImageFormat::Png8,
            SynthFormat::Png16 => ImageFormat::Png16,
            SynthFormat::Jpeg => ImageFormat::Jpeg { quality: a.quality },
            SynthFormat::Exr => ImageFormat::Exr,
        },
    };
    let mut spheres = Vec::new();
    for s in &a.sphere {
        let mut sphere = relume::synth::SynthSphere::default_for(a.size);
        if s != "default" {
            let c: relume::capture::sphere::Circle = s.parse().map_err(|e: String| anyhow::anyhow!(e))?;
            (sphere.x, sphere.y, sphere.r) = (c.x, c.y, c.r);
        }
        sphere.gloss = a.sphere_gloss;
        spheres.push(sphere);
    }
    let extra = relume::synth::SphereCapture {
        lp: spheres.is_empty() || a.keep_lp,
        spheres,
    };
    let out = relume::synth::write_capture_with(&opts, &extra, &a.output)
        .with_context(|| format!("writing synthetic capture {}", a.output.display()))?;
    eprintln!(
        "wrote {} ({} lights){}",
        out.capture.display(),
        out.train_lights.len(),
        out.held
            .as_ref()
            .map(|h| format!(
                ", held-out ground truth {} ({} lights)",
                h.display(),
                out.held_lights.len()
            ))
            .unwrap_or_default()
    );
    Ok(())
}
