//! The texture manifest: the JSON metadata stored in every texture archive and
//! served by `GET /v1/textures/{id}`. Its field names are a public interface.

use serde::{Deserialize, Serialize};

use super::ArchiveError;
use crate::codec::tile::{tiles_across, Group, GroupSet, MAX_BORDER, MAX_TILE_SIZE};
use crate::model::{Bits, FitReport, LightDir, PlaneQuant, QuantParams, ValueSpace, TERMS, TERM_NAMES};
use crate::pyramid::{level_count, levels, MipFilter};

/// Name in `Manifest::format`.
pub const FORMAT_NAME: &str = "relume-texture";
/// Version of the archive layout; readers refuse versions they do not know.
/// Version 1: version-1 tiles, one quantisation (the planes' scale and bias).
pub const FORMAT_VERSION: u32 = 1;
/// Version 2: version-2 tiles, each with its own quantisation
/// (docs/FORMAT.md §5.2); the manifest says `quantisation: "per_tile"`.
pub const FORMAT_VERSION_2: u32 = 2;
/// Version 3: a model-ladder texture (docs/FORMAT.md §9): version-3 tiles,
/// each one rung of the ladder with its own quantisation; the manifest says
/// `quantisation: "per_tile"` and names the ladder in `model`.
pub const FORMAT_VERSION_3: u32 = 3;
/// The `quantisation` of a version-2 manifest.
pub const PER_TILE: &str = "per_tile";

/// One mip level: its size and tile grid, and the PMTiles zoom it is stored at.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LevelInfo {
    pub level: u32,
    pub width: u32,
    pub height: u32,
    pub tiles_x: u32,
    pub tiles_y: u32,
    /// PMTiles zoom = (levels − 1) − level: level 0 is the largest zoom.
    pub zoom: u8,
}

/// One stored plane: value = (q − bias) · scale.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlaneInfo {
    /// `color_r`, `color_g`, `color_b`, `k0`..`k5`, `residual`, `nx`, `ny`, `conf`.
    pub name: String,
    /// `color`, `coef`, `residual` or `normal`: the group the plane is stored in.
    pub group: String,
    pub scale: f32,
    pub bias: f32,
}

/// Everything a client needs to decode tiles and relight.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: String,
    pub version: u32,
    /// Version 2 only: `per_tile` (every tile carries its own quantisation;
    /// the planes' scale and bias are then 1 and 0, unused). Absent in version 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quantisation: Option<String>,
    pub title: Option<String>,
    pub width: u32,
    pub height: u32,
    pub tile_size: u32,
    pub border: u32,
    pub bits: u32,
    pub value_space: ValueSpace,
    pub levels: Vec<LevelInfo>,
    /// Planes in storage order within their group: colour, then k0..k5, then
    /// residual, then the capture's normals (nx, ny, conf), each when stored.
    pub planes: Vec<PlaneInfo>,
    /// The relighting formula, for humans and for checking.
    pub formula: String,
    /// The basis term order, k0..k5.
    pub coefficient_order: Vec<String>,
    /// The light set of the capture (normalised), in .lp order.
    pub lights: Vec<LightDir>,
    pub fit: Option<FitReport>,
    /// What the texture was imported from instead of fitted, e.g.
    /// `ptm:PTM_FORMAT_JPEG_LRGB` (then `fit` is null and no residual is
    /// stored); absent for a fitted texture.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub imported_from: Option<String>,
    /// For an import that resampled its source into the biquadratic (an HSH
    /// `.rti`): the RMSE of the result against the source over the
    /// resampling lights, in 8-bit units; absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub import_rmse: Option<f64>,
    /// SHA-256 of the capture archive the texture was fitted from, if known.
    pub source_sha256: Option<String>,
    /// The mip filter that built levels 1.. (`refactor` or `naive`).
    pub mip_filter: String,
    /// Version 2 only: what the tiles cost and what storing them adds to the
    /// relit image, per level (docs/FORMAT.md §5.5). Absent in version 1 and
    /// in version-2 archives written before it existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub storage: Option<StorageSummary>,
    /// Version 3 only: the model ladder the tiles store (docs/FORMAT.md §9).
    /// Absent in versions 1 and 2, so their manifests are unchanged.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<LadderModel>,
}

/// The `model` of a version-3 manifest: which ladder the tiles store.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LadderModel {
    /// What was asked of the fit: `auto` (a rung per tile by
    /// cross-validation) or one rung's name (`lrgb-hsh16`, …).
    pub choice: String,
    /// The basis of rungs 2–4 (`hsh16`, docs/MODEL.md §2).
    pub basis: String,
    /// Per level, level 0 first, how many tiles store each rung.
    pub levels: Vec<LevelRungs>,
    /// The error budget E the tiles were stored within (docs/FORMAT.md
    /// §9.5, `fit --max-error`); absent: each plane at 8 bits over its
    /// tile's range, as before budgets (such manifests are unchanged).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_error: Option<f32>,
}

/// Tiles per rung of one level of a ladder texture.
#[derive(Clone, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct LevelRungs {
    pub level: u32,
    pub ptm: u64,
    pub lrgb: u64,
    pub twolobe: u64,
    pub rgb: u64,
}

impl LevelRungs {
    /// Counts one more tile of `rung`.
    pub fn add(&mut self, rung: crate::model::ladder::Rung) {
        use crate::model::ladder::Rung;
        match rung {
            Rung::Ptm => self.ptm += 1,
            Rung::Lrgb(_) => self.lrgb += 1,
            Rung::TwoLobe(_) => self.twolobe += 1,
            Rung::Rgb(_) => self.rgb += 1,
        }
    }
    /// Every tile counted.
    pub fn total(&self) -> u64 {
        self.ptm + self.lrgb + self.twolobe + self.rgb
    }
}

/// What a version-2 archive's tiles cost and add (docs/FORMAT.md §5.5):
/// every number can be recomputed from the archive's tiles and the
/// unquantised levels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StorageSummary {
    /// The error budget the tiles were written to (RMSE, 8-bit units,
    /// G-metric, docs/FORMAT.md §5.3); null for fixed depths (`--per-tile`).
    pub max_error: Option<f32>,
    /// Bytes of the distinct tile payloads of every level per level-0 texel
    /// (the archive's header, directories and this manifest not counted).
    pub tile_bytes_per_texel: f64,
    /// Per coefficient plane k0..k5, `[min, max]` of the values the tiles
    /// decode to over every level's core texels (`[0, 0]` when none is
    /// finite): one range per plane, for the exports that need one (the
    /// relight web format, KTX2; [`Manifest::single_quant`]).
    pub coef_range: [[f32; 2]; TERMS],
    /// One entry per level, level 0 first.
    pub levels: Vec<LevelStorage>,
    /// The bound the residual plane is stored within: its RMSE (8-bit units,
    /// against the unquantised residual, over each tile's core texels);
    /// absent when the archive has no residual plane or its writer states
    /// none (then each residual code is within half its tile's step).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual_max_error: Option<f32>,
    /// The bound the normal group is stored within: the RMS error of n_x,
    /// n_y and conf in 8-bit steps of their full ranges, over each tile's
    /// core texels; absent when the archive stores no normals or its writer
    /// states none (then each code is within half its tile's step).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normal_max_error: Option<f32>,
}

/// One level of a [`StorageSummary`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LevelStorage {
    pub level: u32,
    /// Bytes of the level's distinct tile payloads (a payload stored earlier,
    /// e.g. by a coarser level, counted there) per texel of the level.
    pub bytes_per_texel: f64,
    /// RMSE (8-bit units, per channel, G-metric over the hemisphere of
    /// lights) that storing the colour and coefficients adds over all the
    /// level's texels, against the unquantised level: the root of the mean
    /// of the tiles' squared errors weighted by their core texels.
    pub added_rmse: f64,
    /// The largest added RMSE of any one tile of the level (over its core
    /// texels): what the budget bounds.
    #[serde(default)]
    pub added_rmse_max: f64,
}

/// The relighting formula recorded in every manifest.
pub const FORMULA: &str =
    "C_c = k · base_c · f(lu, lv); f = k0·lu² + k1·lv² + k2·lu·lv + k3·lu + k4·lv + k5; \
k_j = (q_j − bias_j) · scale_j; base_c = q_c / (2^bits − 1)";

/// Names of the colour planes, in storage order.
pub const COLOR_PLANES: [&str; 3] = ["color_r", "color_g", "color_b"];
/// Names of the coefficient planes, in storage order.
pub const COEF_PLANES: [&str; TERMS] = ["k0", "k1", "k2", "k3", "k4", "k5"];
/// Name of the residual plane.
pub const RESIDUAL_PLANE: &str = "residual";
/// Names of the normal planes, in storage order: the normal's x and y (codes
/// mapping [−1, 1] linearly; z = sqrt(max(0, 1 − x² − y²))) and the
/// stereo confidence in [0, 1] (docs/FORMAT.md §1).
pub const NORMAL_PLANES: [&str; 3] = ["nx", "ny", "conf"];
/// The largest texture side (2^31): its pyramid has at most 32 levels, so
/// every zoom fits PMTiles' 0..=31.
pub const MAX_SIDE: u32 = 1 << 31;

/// What [`build_manifest`] needs: everything about a texture but its tiles.
#[derive(Clone, Debug)]
pub struct ManifestInput {
    pub width: u32,
    pub height: u32,
    pub tile_size: u32,
    pub border: u32,
    pub value_space: ValueSpace,
    /// Coefficient quantisation shared by all levels (it also gives the bit depth).
    pub quant: QuantParams,
    /// Quantisation of the residual plane; None stores no residual.
    pub residual: Option<PlaneQuant>,
    pub lights: Vec<LightDir>,
    pub fit: Option<FitReport>,
    pub title: Option<String>,
    pub source_sha256: Option<String>,
    pub mip_filter: MipFilter,
}

/// What is wrong with a manifest: foreign (another format or version) or invalid.
#[derive(Debug)]
pub(crate) enum ManifestProblem {
    Foreign(String),
    Invalid(String),
}

impl ManifestProblem {
    /// As a reader sees it: foreign → not an archive of ours, else corrupt.
    pub(crate) fn when_reading(self) -> ArchiveError {
        match self {
            ManifestProblem::Foreign(m) => ArchiveError::NotAnArchive(format!("metadata: {m}")),
            ManifestProblem::Invalid(m) => ArchiveError::Corrupt(format!("manifest: {m}")),
        }
    }
    /// As a writer sees it: the caller's input is wrong.
    pub(crate) fn when_writing(self) -> ArchiveError {
        match self {
            ManifestProblem::Foreign(m) | ManifestProblem::Invalid(m) => {
                ArchiveError::BadInput(format!("manifest: {m}"))
            }
        }
    }
}

use ManifestProblem::{Foreign, Invalid};

/// Builds a complete manifest: the level list (sizes, tile grids, zooms), the
/// planes with their quantisation, the formula. Checks it as a reader would
/// ([`ArchiveError::BadInput`] if that fails).
pub fn build_manifest(input: ManifestInput) -> Result<Manifest, ArchiveError> {
    let bits = input.quant.bits;
    if input.width == 0 || input.height == 0 || input.width > MAX_SIDE || input.height > MAX_SIDE {
        return Err(ArchiveError::BadInput(format!(
            "texture size {}×{} (each side must be 1 to 2^31)",
            input.width, input.height
        )));
    }
    if input.tile_size == 0 || input.tile_size > MAX_TILE_SIZE {
        return Err(ArchiveError::BadInput(format!(
            "tile size {} (must be 1 to {MAX_TILE_SIZE})",
            input.tile_size
        )));
    }
    let count = level_count(input.width, input.height);
    let levels = levels(input.width, input.height)
        .map(|l| LevelInfo {
            level: l.level,
            width: l.width,
            height: l.height,
            tiles_x: tiles_across(l.width, input.tile_size),
            tiles_y: tiles_across(l.height, input.tile_size),
            zoom: (count - 1 - l.level) as u8,
        })
        .collect();
    let color_scale = 1.0 / bits.max_code() as f32;
    let mut planes: Vec<PlaneInfo> = COLOR_PLANES
        .iter()
        .map(|name| PlaneInfo {
            name: name.to_string(),
            group: Group::Color.name().into(),
            scale: color_scale,
            bias: 0.0,
        })
        .collect();
    planes.extend(
        COEF_PLANES
            .iter()
            .zip(&input.quant.coef)
            .map(|(name, q)| PlaneInfo {
                name: name.to_string(),
                group: Group::Coef.name().into(),
                scale: q.scale,
                bias: q.bias,
            }),
    );
    if let Some(q) = input.residual {
        planes.push(PlaneInfo {
            name: RESIDUAL_PLANE.into(),
            group: Group::Residual.name().into(),
            scale: q.scale,
            bias: q.bias,
        });
    }
    let manifest = Manifest {
        format: FORMAT_NAME.into(),
        version: FORMAT_VERSION,
        quantisation: None,
        title: input.title,
        width: input.width,
        height: input.height,
        tile_size: input.tile_size,
        border: input.border,
        bits: bits.count(),
        value_space: input.value_space,
        levels,
        planes,
        formula: FORMULA.into(),
        coefficient_order: TERM_NAMES.iter().map(|s| s.to_string()).collect(),
        lights: input.lights,
        fit: input.fit,
        imported_from: None,
        import_rmse: None,
        source_sha256: input.source_sha256,
        mip_filter: input.mip_filter.name().into(),
        storage: None,
        model: None,
    };
    manifest.check().map_err(ManifestProblem::when_writing)?;
    Ok(manifest)
}

impl Manifest {
    /// True when every tile carries its own quantisation (version 2).
    pub fn per_tile_quantisation(&self) -> bool {
        self.version == FORMAT_VERSION_2
    }

    /// True for a model-ladder texture (version 3, docs/FORMAT.md §9).
    pub fn is_ladder(&self) -> bool {
        self.version == FORMAT_VERSION_3
    }

    /// Refuses a ladder texture for a path that only reads the paper's
    /// biquadratic (version 1 and 2 tiles): `what` names the path, the
    /// error the rungs the texture stores.
    pub fn require_ptm(&self, what: &str) -> Result<(), ArchiveError> {
        match &self.model {
            Some(m) if self.is_ladder() => Err(ArchiveError::ModelNotSupported(format!(
                "{what} reads the biquadratic (ptm) model only; this texture stores the model ladder \
                 '{}' (basis {}, level 0 tiles: {})",
                m.choice,
                m.basis,
                m.levels.first().map_or_else(String::new, |l| format!(
                    "ptm {}, lrgb {}, twolobe {}, rgb {}",
                    l.ptm, l.lrgb, l.twolobe, l.rgb
                ))
            ))),
            _ if self.is_ladder() => Err(ArchiveError::ModelNotSupported(format!(
                "{what} reads the biquadratic (ptm) model only; this texture stores the model ladder"
            ))),
            _ => Ok(()),
        }
    }

    /// One coefficient quantisation for the whole texture at the manifest's
    /// depth, for exports that need one range per plane: version 1's planes;
    /// for version 2 the range the tiles decode to (`storage.coef_range`,
    /// docs/FORMAT.md §5.5), None when the manifest has no storage summary
    /// (then only a pass over every tile can tell).
    pub fn single_quant(&self) -> Result<Option<QuantParams>, ArchiveError> {
        if !self.per_tile_quantisation() {
            return self.quant_params().map(Some);
        }
        Ok(self.single_quant_at(self.bit_depth()?))
    }

    /// Version 2: [`Manifest::single_quant`]'s range at depth `bits` (e.g.
    /// 8 for an 8-bit export of a texture whose tiles go up to 16); None in
    /// version 1 (its planes fix the depth) or without a storage summary.
    pub fn single_quant_at(&self, bits: Bits) -> Option<QuantParams> {
        if !self.per_tile_quantisation() {
            return None;
        }
        self.storage.as_ref().map(|s| QuantParams {
            bits,
            coef: s.coef_range.map(|[lo, hi]| PlaneQuant::for_range(lo, hi, bits)),
        })
    }

    /// The bit depth of every plane (version 2: the deepest a tile's group may use).
    pub fn bit_depth(&self) -> Result<Bits, ArchiveError> {
        Bits::from_u32(self.bits).map_err(|e| ArchiveError::Corrupt(format!("manifest: {e}")))
    }

    /// The coefficient quantisation, from the k0..k5 planes.
    pub fn quant_params(&self) -> Result<QuantParams, ArchiveError> {
        let bits = self.bit_depth()?;
        let mut coef = [PlaneQuant {
            scale: 1.0,
            bias: 0.0,
        }; TERMS];
        for (j, name) in COEF_PLANES.iter().enumerate() {
            let p = self
                .planes
                .iter()
                .find(|p| p.name == *name)
                .ok_or_else(|| ArchiveError::Corrupt(format!("the manifest has no plane {name}")))?;
            coef[j] = PlaneQuant {
                scale: p.scale,
                bias: p.bias,
            };
        }
        Ok(QuantParams { bits, coef })
    }

    /// The residual plane's quantisation, if the texture stores one.
    pub fn residual_quant(&self) -> Option<PlaneQuant> {
        self.planes
            .iter()
            .find(|p| p.name == RESIDUAL_PLANE)
            .map(|p| PlaneQuant {
                scale: p.scale,
                bias: p.bias,
            })
    }

    /// The normal planes' quantisation (nx, ny, conf), if the texture stores
    /// the capture's normals.
    pub fn normal_quant(&self) -> Option<[PlaneQuant; 3]> {
        let find = |name: &str| {
            self.planes.iter().find(|p| p.name == name).map(|p| PlaneQuant {
                scale: p.scale,
                bias: p.bias,
            })
        };
        Some([
            find(NORMAL_PLANES[0])?,
            find(NORMAL_PLANES[1])?,
            find(NORMAL_PLANES[2])?,
        ])
    }

    /// Whether every tile holds the capture's normals (the `normal` group).
    pub fn has_normals(&self) -> bool {
        self.normal_quant().is_some()
    }

    /// Lists the normal planes (after every other plane): nx and ny mapping
    /// [−1, 1], conf mapping [0, 1] onto the full code range of the texture's bits.
    pub fn add_normal_planes(&mut self) -> Result<(), ArchiveError> {
        if self.has_normals() {
            return Ok(());
        }
        let bits = self.bit_depth()?;
        for (name, lo) in NORMAL_PLANES.iter().zip([-1.0, -1.0, 0.0]) {
            let q = PlaneQuant::for_range(lo, 1.0, bits);
            self.planes.push(PlaneInfo {
                name: name.to_string(),
                group: Group::Normal.name().into(),
                scale: q.scale,
                bias: q.bias,
            });
        }
        self.check().map_err(ManifestProblem::when_writing)
    }

    /// The plane groups every tile holds.
    pub fn groups(&self) -> GroupSet {
        let mut set = GroupSet::RELIGHT;
        if self.residual_quant().is_some() {
            set = set.with(Group::Residual);
        }
        if self.has_normals() {
            set = set.with(Group::Normal);
        }
        set
    }

    pub fn level(&self, level: u32) -> Option<&LevelInfo> {
        self.levels.get(level as usize)
    }

    /// The largest stored tile, in texels: (tile_size + 2·border)².
    pub fn max_tile_texels(&self) -> usize {
        let side = self.tile_size as usize + 2 * self.border as usize;
        side * side
    }

    /// Checks everything a reader relies on (see [`Manifest::check`]):
    /// [`ArchiveError::NotAnArchive`] for another format or version, else
    /// [`ArchiveError::Corrupt`].
    pub fn validate(&self) -> Result<(), ArchiveError> {
        self.check().map_err(ManifestProblem::when_reading)
    }

    /// Format and version, sizes, the level list against the level maths, the
    /// plane list and its numbers.
    pub(crate) fn check(&self) -> Result<(), ManifestProblem> {
        if self.format != FORMAT_NAME {
            return Err(Foreign(format!(
                "format '{}' is not '{FORMAT_NAME}'",
                self.format
            )));
        }
        match (self.version, self.quantisation.as_deref()) {
            (FORMAT_VERSION, None) => {}
            (FORMAT_VERSION_2 | FORMAT_VERSION_3, Some(PER_TILE)) => {}
            (FORMAT_VERSION | FORMAT_VERSION_2 | FORMAT_VERSION_3, q) => {
                return Err(Invalid(format!(
                    "version {} with quantisation {q:?} (version 1 has none, versions 2 and 3 '{PER_TILE}')",
                    self.version
                )))
            }
            (v, _) => {
                return Err(Foreign(format!(
                    "format version {v} (this reader knows {FORMAT_VERSION}, {FORMAT_VERSION_2} and {FORMAT_VERSION_3})"
                )))
            }
        }
        self.check_model()?;
        let (w, h) = (self.width, self.height);
        if w == 0 || h == 0 || w > MAX_SIDE || h > MAX_SIDE {
            return Err(Invalid(format!(
                "texture size {w}×{h} (each side must be 1 to 2^31)"
            )));
        }
        if self.tile_size == 0 || self.tile_size > MAX_TILE_SIZE {
            return Err(Invalid(format!(
                "tile size {} (must be 1 to {MAX_TILE_SIZE})",
                self.tile_size
            )));
        }
        if self.border > MAX_BORDER || self.border > self.tile_size {
            return Err(Invalid(format!(
                "border {} (must be at most the tile size and {MAX_BORDER})",
                self.border
            )));
        }
        Bits::from_u32(self.bits).map_err(|e| Invalid(e.to_string()))?;
        let count = level_count(w, h);
        if self.levels.len() != count as usize {
            return Err(Invalid(format!(
                "{} levels listed, a {w}×{h} texture has {count}",
                self.levels.len()
            )));
        }
        for (info, l) in self.levels.iter().zip(levels(w, h)) {
            let want = LevelInfo {
                level: l.level,
                width: l.width,
                height: l.height,
                tiles_x: tiles_across(l.width, self.tile_size),
                tiles_y: tiles_across(l.height, self.tile_size),
                zoom: (count - 1 - l.level) as u8,
            };
            if *info != want {
                return Err(Invalid(format!("level entry {info:?} should be {want:?}")));
            }
        }
        if let Some(storage) = &self.storage {
            self.check_storage(storage)?;
        }
        let mut names: Vec<&str> = COLOR_PLANES.iter().chain(&COEF_PLANES).copied().collect();
        // the optional groups by count: 10 = residual, 12 = normals, 13 = both
        match self.planes.len() {
            9 => {}
            10 => names.push(RESIDUAL_PLANE),
            12 => names.extend(NORMAL_PLANES),
            13 => {
                names.push(RESIDUAL_PLANE);
                names.extend(NORMAL_PLANES);
            }
            n => return Err(Invalid(format!("{n} planes listed (must be 9, 10, 12 or 13)"))),
        }
        for (p, name) in self.planes.iter().zip(&names) {
            let group = match *name {
                n if COLOR_PLANES.contains(&n) => Group::Color,
                n if NORMAL_PLANES.contains(&n) => Group::Normal,
                RESIDUAL_PLANE => Group::Residual,
                _ => Group::Coef,
            };
            if p.name != *name || p.group != group.name() {
                return Err(Invalid(format!(
                    "plane '{}' in group '{}' where {name} in group {} belongs",
                    p.name,
                    p.group,
                    group.name()
                )));
            }
            if !(p.scale.is_finite() && p.bias.is_finite()) {
                return Err(Invalid(format!(
                    "plane {name} has scale {} and bias {}",
                    p.scale, p.bias
                )));
            }
        }
        Ok(())
    }
}

impl Manifest {
    /// A `model` exactly in version 3, with a known basis and one rung count
    /// per level that adds up to the level's tiles.
    fn check_model(&self) -> Result<(), ManifestProblem> {
        match (&self.model, self.is_ladder()) {
            (None, false) => Ok(()),
            (Some(_), false) => Err(Invalid(format!(
                "a model ladder in a version-{} manifest",
                self.version
            ))),
            (None, true) => Err(Invalid("a version-3 manifest without its model".into())),
            (Some(m), true) => {
                if crate::model::ladder::Basis::from_name(&m.basis).is_none() {
                    return Err(Invalid(format!("unknown ladder basis '{}'", m.basis)));
                }
                if m.levels.len() != self.levels.len() {
                    return Err(Invalid(format!(
                        "the model lists {} levels, the texture has {}",
                        m.levels.len(),
                        self.levels.len()
                    )));
                }
                for (i, (r, info)) in m.levels.iter().zip(&self.levels).enumerate() {
                    let tiles = info.tiles_x as u64 * info.tiles_y as u64;
                    if r.level as usize != i || r.total() != tiles {
                        return Err(Invalid(format!(
                            "model level entry {i} counts {} tiles, the level has {tiles}",
                            r.total()
                        )));
                    }
                }
                Ok(())
            }
        }
    }

    /// A storage summary belongs to version 2 and lists every level in
    /// order with finite, non-negative numbers.
    fn check_storage(&self, storage: &StorageSummary) -> Result<(), ManifestProblem> {
        if !self.per_tile_quantisation() {
            return Err(Invalid("a storage summary in a version-1 manifest".into()));
        }
        if storage.levels.len() != self.levels.len() {
            return Err(Invalid(format!(
                "the storage summary lists {} levels, the texture has {}",
                storage.levels.len(),
                self.levels.len()
            )));
        }
        let fine = |v: f64| v.is_finite() && v >= 0.0;
        let budget_fine = storage.max_error.is_none_or(|e| fine(e as f64))
            && storage.residual_max_error.is_none_or(|e| fine(e as f64))
            && storage.normal_max_error.is_none_or(|e| fine(e as f64));
        let ranges_fine = storage
            .coef_range
            .iter()
            .all(|[lo, hi]| lo.is_finite() && hi.is_finite() && lo <= hi);
        if !budget_fine || !ranges_fine || !fine(storage.tile_bytes_per_texel) {
            return Err(Invalid(format!(
                "storage summary budget {:?}, {} tile bytes per texel, coefficient ranges {:?}",
                storage.max_error, storage.tile_bytes_per_texel, storage.coef_range
            )));
        }
        for (i, l) in storage.levels.iter().enumerate() {
            if l.level as usize != i
                || !(fine(l.bytes_per_texel) && fine(l.added_rmse) && fine(l.added_rmse_max))
            {
                return Err(Invalid(format!("storage summary entry {i}: {l:?}")));
            }
        }
        Ok(())
    }
}
