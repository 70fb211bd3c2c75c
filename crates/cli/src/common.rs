//! Arguments shared by several subcommands, each validated once.

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;
use nef_data::{EdgeDetector, EdgeMaps, PhotoEdgeDetector};
use nef_field::FieldKind;
use nef_geometry::Aabb;
use nef_render::TrainConfig;

/// Where the training edge maps come from (`--edges`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum EdgesArg {
    /// Detect them on the renders when the scene's colour images have a transparent
    /// background (renders of an isolated object, as in ABC-NEF); otherwise read the
    /// scene's maps where it has them, else detect them with the photograph detector.
    #[default]
    Auto,
    /// Read the scene's edge-map files (PiDiNet's in ABC-NEF).
    Files,
    /// Always detect them on the colour images with the render detector.
    Detect,
    /// Always detect them with the photograph detector (multi-scale gradients, thin edges,
    /// thresholds relative to each image's noise).
    Photo,
}

impl EdgesArg {
    /// The loader's setting.
    pub fn maps(self) -> EdgeMaps {
        match self {
            EdgesArg::Auto => EdgeMaps::Auto(EdgeDetector::default()),
            EdgesArg::Files => EdgeMaps::Files,
            EdgesArg::Detect => EdgeMaps::Detect(EdgeDetector::default()),
            EdgesArg::Photo => EdgeMaps::DetectPhoto(PhotoEdgeDetector::default()),
        }
    }
}

/// What `nef train` and `nef reconstruct` share: the scene and the training.
#[derive(Debug, Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    #[command(flatten)]
    pub training: TrainingArgs,
    /// Continue a killed run into the same output folder from its last saved training
    /// state (written every few seconds); a fresh run when there is none.
    #[arg(long)]
    pub resume: bool,
    /// Least seconds between two saves of the training state (what --resume continues
    /// from); longer when a save takes over a twentieth of it (a large grid's state).
    #[arg(long, value_name = "SECONDS", default_value_t = nef_render::DEFAULT_STATE_EVERY_SECONDS)]
    pub state_every: f64,
}

impl RunArgs {
    /// Checks what the user typed.
    pub fn validate(&self) -> Result<()> {
        self.scene.validate()?;
        self.training.validate()?;
        if !(self.state_every.is_finite() && self.state_every >= 0.0) {
            bail!("--state-every must be a non-negative number of seconds");
        }
        Ok(())
    }

    /// The training recipe with the budget, seed and state saving given.
    pub fn train_config(&self) -> TrainConfig {
        let mut cfg = self.training.train_config();
        cfg.state_every_seconds = self.state_every;
        cfg
    }
}

/// The scene to train on and how to read it.
#[derive(Debug, Args)]
pub struct SceneArgs {
    /// Scene folder: ABC-NEF / NeRF layout, EMAP layout, or a photo capture: a COLMAP
    /// sparse model (sparse/0, text or binary, photographs in images/), LLFF
    /// (poses_bounds.npy), instant-ngp / nerfstudio (transforms.json), NeuS / IDR
    /// (cameras.npz with image/ and mask/), or projection matrices (cameras/*.projmatrix
    /// with images/).
    #[arg(long, value_name = "DIR")]
    pub scene: PathBuf,
    /// Width the edge maps are resized to for training.
    #[arg(long, default_value_t = 400)]
    pub resolution: u32,
    /// Where the edge maps come from.
    #[arg(long, value_enum, default_value_t = EdgesArg::Auto)]
    pub edges: EdgesArg,
    /// Fail when any view is unusable (unreadable image, bad pose) instead of skipping it.
    #[arg(long)]
    pub strict: bool,
    /// A capture's region of interest in its own world frame (COLMAP, projection
    /// matrices); default: from the sparse points, else the hull of the views' edges.
    #[arg(long, value_name = "x0,y0,z0,x1,y1,z1", value_parser = crate::extract::parse_bounds)]
    pub bbox: Option<Aabb>,
}

impl SceneArgs {
    /// How to load the scene: at `--resolution`, with `--edges`, `--strict` and `--bbox`.
    pub fn load_options(&self) -> nef_data::LoadOptions {
        nef_data::LoadOptions {
            resolution: Some(self.resolution),
            edges: self.edges.maps(),
            strict: self.strict,
            bbox: self.bbox,
            ..nef_data::LoadOptions::default()
        }
    }

    /// Checks what the user typed.
    pub fn validate(&self) -> Result<()> {
        if self.resolution == 0 {
            bail!("--resolution must be at least 1 pixel");
        }
        Ok(())
    }
}

/// Which field to train, for how long, from which seed.
#[derive(Debug, Args)]
pub struct TrainingArgs {
    /// Which field to fit.
    #[arg(long, default_value = "voxel", value_parser = field_kind_parser())]
    pub field: FieldKind,
    /// Training steps (default: the field's recipe).
    #[arg(long, conflicts_with = "seconds")]
    pub steps: Option<u64>,
    /// Training time budget in seconds, instead of a step count.
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Seed of every random choice.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

impl TrainingArgs {
    /// Checks what the user typed.
    pub fn validate(&self) -> Result<()> {
        if self.steps == Some(0) {
            bail!("--steps must be at least 1");
        }
        if let Some(s) = self.seconds
            && !(s.is_finite() && s > 0.0)
        {
            bail!("--seconds must be a positive number, got {s}");
        }
        Ok(())
    }

    /// The field's recipe with the budget and seed given.
    pub fn train_config(&self) -> TrainConfig {
        let mut cfg = TrainConfig::for_kind(self.field);
        cfg.seed = self.seed;
        if let Some(s) = self.steps {
            cfg.steps = Some(s);
            cfg.seconds = None;
        }
        if let Some(s) = self.seconds {
            cfg.seconds = Some(s);
            cfg.steps = None;
        }
        cfg
    }
}

/// The `--field` values, with their descriptions, from nef-field's list of kinds.
fn field_kind_parser() -> impl clap::builder::TypedValueParser<Value = FieldKind> {
    use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
    PossibleValuesParser::new(FieldKind::ALL.map(|k| PossibleValue::new(k.name()).help(k.about())))
        // Only the names above get here, and each parses.
        .map(|s| s.parse::<FieldKind>().unwrap_or(FieldKind::Voxel))
}

/// The bar of a training run: a thousandth per tick, hidden with `--quiet`.
pub fn training_bar(quiet: bool) -> indicatif::ProgressBar {
    let bar = if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(1000)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} training [{elapsed_precise}] {bar:30} {percent:>3}% {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}
