//! Tile geometry: where a tile lies in its level, its core and its borders.

/// Border widths of a tile, per side, in texels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub struct Borders {
    pub left: u32,
    pub top: u32,
    pub right: u32,
    pub bottom: u32,
}

/// Where a tile lies in its level: core origin and size, and its borders.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct TileGeometry {
    /// Core origin in texels of the level.
    pub x: u32,
    pub y: u32,
    pub core_width: u32,
    pub core_height: u32,
    pub border: Borders,
}

impl TileGeometry {
    /// Tile (tx, ty) of a level_w × level_h level with tiles of `tile_size`
    /// and `border`: the core is the remaining texels at the right and bottom
    /// edges, and the border is cut to the texels that exist. None for a tile
    /// outside the grid or a zero tile size.
    pub fn for_tile(
        level_w: u32,
        level_h: u32,
        tile_size: u32,
        border: u32,
        tx: u32,
        ty: u32,
    ) -> Option<TileGeometry> {
        if tile_size == 0 {
            return None;
        }
        let x = tx.checked_mul(tile_size).filter(|&x| x < level_w)?;
        let y = ty.checked_mul(tile_size).filter(|&y| y < level_h)?;
        let core_width = tile_size.min(level_w - x);
        let core_height = tile_size.min(level_h - y);
        Some(TileGeometry {
            x,
            y,
            core_width,
            core_height,
            border: Borders {
                left: border.min(x),
                top: border.min(y),
                right: border.min(level_w - x - core_width),
                bottom: border.min(level_h - y - core_height),
            },
        })
    }

    /// Width of the stored rectangle (core + left and right borders).
    pub fn stored_width(&self) -> u32 {
        self.border.left + self.core_width + self.border.right
    }
    pub fn stored_height(&self) -> u32 {
        self.border.top + self.core_height + self.border.bottom
    }
    /// Top-left of the stored rectangle, in texels of the level.
    pub fn stored_origin(&self) -> (u32, u32) {
        (self.x - self.border.left, self.y - self.border.top)
    }
}

/// The number of tiles across `n` texels: ⌈n / tile_size⌉.
pub fn tiles_across(n: u32, tile_size: u32) -> u32 {
    n.div_ceil(tile_size.max(1))
}
