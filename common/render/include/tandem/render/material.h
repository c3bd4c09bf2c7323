// Procedural solid materials of the synthetic renderer.
//
// A material is a 3D ("solid") texture: its albedo is a function of the
// surface point in the object's local frame (metres), so no UV mapping is
// needed and the colour of a surface point is the same from every view.
#pragma once

#include <cstdint>

#include <Eigen/Core>

#include "tandem/render/random.h"

namespace tandem::render {

/// The pattern families; every one is modulated by a fine noise layer
/// (`detail_amplitude`) except kUniform, which stays near-uniform.
enum class Pattern {
  kUniform,   ///< low texture: colour_a with +-2% noise
  kNoise,     ///< fractal value noise (several octaves) between colour_a and colour_b
  kTiles,     ///< checker tiles of size scale_m with grout lines and per-tile jitter
  kStripes,   ///< soft-edged stripes of period scale_m along stripe_dir
  kBlotches,  ///< thresholded fractal noise: patches of colour_b on colour_a
};
const char* PatternName(Pattern pattern);

/// A solid texture. Colours are linear albedos in [0, 1].
struct Material {
  Pattern pattern = Pattern::kUniform;
  Eigen::Vector3f color_a{0.6f, 0.6f, 0.6f};
  Eigen::Vector3f color_b{0.3f, 0.3f, 0.3f};
  float scale_m = 0.3f;           ///< main feature size (noise period, tile size, stripe period)
  int octaves = 3;                ///< fractal octaves of kNoise / kBlotches, 1..6
  float detail_amplitude = 0.15f; ///< relative albedo modulation of the fine noise layer
  float detail_scale_m = 0.05f;   ///< period of the fine noise layer
  float threshold = 0.0f;         ///< kBlotches: noise level in [-1, 1] above which colour_b shows
  float grout_fraction = 0.06f;   ///< kTiles: grout width as a fraction of the tile size
  Eigen::Vector3f stripe_dir{1.0f, 0.0f, 0.0f};  ///< kStripes: unit direction (local frame)
  Eigen::Vector3f offset{0.0f, 0.0f, 0.0f};      ///< pattern origin shift (local frame, m)
  uint32_t noise_seed = 0;        ///< lattice hash seed
};

/// What a surface is, so that drawn materials look plausible for it.
enum class SurfaceKind { kFloor, kWall, kCeiling, kObject };

/// Draws a material (pattern, colours, scales) for a surface.
Material RandomMaterial(SurfaceKind kind, Rng* rng);

/// Albedo at local point `p_local` (m) of a surface whose local unit normal
/// is `n_local` (used by kTiles to lay the tiles in the surface's plane).
Eigen::Vector3f EvaluateAlbedo(const Material& material, const Eigen::Vector3f& p_local,
                               const Eigen::Vector3f& n_local);

/// Value noise in [-1, 1] with unit lattice period, and its fractal sum
/// (octaves of doubling frequency and halving amplitude, normalised to
/// [-1, 1]). Exposed for tests.
float ValueNoise(const Eigen::Vector3f& p, uint32_t seed);
float FractalNoise(const Eigen::Vector3f& p, int octaves, uint32_t seed);

}  // namespace tandem::render
