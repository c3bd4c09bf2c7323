#include "tandem/render/material.h"

#include <algorithm>
#include <cmath>

namespace tandem::render {
namespace {

// floor() without the libm call (the renderer calls this per pixel).
inline int FastFloor(float x) {
  const int i = static_cast<int>(x);
  return i - (x < static_cast<float>(i));
}

inline uint32_t HashLattice(int x, int y, int z, uint32_t seed) {
  uint32_t h = seed ^ (uint32_t(x) * 0x8DA6B343u) ^ (uint32_t(y) * 0xD8163841u) ^ (uint32_t(z) * 0xCB1AB31Fu);
  h ^= h >> 16;
  h *= 0x7FEB352Du;
  h ^= h >> 15;
  h *= 0x846CA68Bu;
  h ^= h >> 16;
  return h;
}

inline float Smooth(float t) { return t * t * (3.0f - 2.0f * t); }
inline float Lerp(float a, float b, float t) { return a + (b - a) * t; }
inline float SmoothStep(float e0, float e1, float x) {
  const float t = std::clamp((x - e0) / (e1 - e0), 0.0f, 1.0f);
  return Smooth(t);
}
inline float Fract(float x) { return x - float(FastFloor(x)); }

// Value noise from a permutation table (classic lattice noise): far cheaper
// per pixel than hashing all eight lattice corners. The table is built from
// a fixed splitmix sequence, so it is identical on every platform; the seed
// shifts the lattice and permutes the value index.
struct NoiseTables {
  uint8_t perm[512];
  float value[256];
};

NoiseTables BuildNoiseTables() {
  NoiseTables t;
  uint64_t state = 0x5EEDF00Dull;
  for (int i = 0; i < 256; ++i) t.perm[i] = uint8_t(i);
  for (int i = 255; i > 0; --i) {
    const int j = int(SplitMix64(&state) % uint64_t(i + 1));
    std::swap(t.perm[i], t.perm[j]);
  }
  for (int i = 0; i < 256; ++i) t.perm[256 + i] = t.perm[i];
  for (int i = 0; i < 256; ++i) t.value[i] = float(SplitMix64(&state) >> 40) * (2.0f / 16777216.0f) - 1.0f;
  return t;
}

const NoiseTables kNoise = BuildNoiseTables();

inline float Noise(const Eigen::Vector3f& p, uint32_t seed) {
  const int ix = FastFloor(p.x()), iy = FastFloor(p.y()), iz = FastFloor(p.z());
  const float fx = Smooth(p.x() - float(ix)), fy = Smooth(p.y() - float(iy)), fz = Smooth(p.z() - float(iz));
  const int X = int((uint32_t(ix) + seed) & 255u), Y = int((uint32_t(iy) + (seed >> 8)) & 255u);
  const int Z = int((uint32_t(iz) + (seed >> 16)) & 255u);
  const int s = int((seed >> 24) & 255u);
  const uint8_t* P = kNoise.perm;
  const float* V = kNoise.value;
  const int a = P[X] + Y, b = P[X + 1] + Y;
  const int aa = P[a] + Z, ab = P[a + 1] + Z, ba = P[b] + Z, bb = P[b + 1] + Z;
  const float x00 = Lerp(V[P[aa] ^ s], V[P[ba] ^ s], fx), x10 = Lerp(V[P[ab] ^ s], V[P[bb] ^ s], fx);
  const float x01 = Lerp(V[P[aa + 1] ^ s], V[P[ba + 1] ^ s], fx), x11 = Lerp(V[P[ab + 1] ^ s], V[P[bb + 1] ^ s], fx);
  return Lerp(Lerp(x00, x10, fy), Lerp(x01, x11, fy), fz);
}

Eigen::Vector3f Mix(const Eigen::Vector3f& a, const Eigen::Vector3f& b, float t) { return a + (b - a) * t; }

Eigen::Vector3f RandomColor(Rng* rng, double min_value, double max_value, double saturation) {
  // Hue / value / saturation drawn, converted from HSV.
  const double h = rng->Uniform(0.0, 6.0);
  const double v = rng->Uniform(min_value, max_value);
  const double s = saturation * rng->Uniform();
  const double c = v * s;
  const double x = c * (1.0 - std::abs(std::fmod(h, 2.0) - 1.0));
  double r = 0, g = 0, b = 0;
  switch (int(h)) {
    case 0: r = c; g = x; break;
    case 1: r = x; g = c; break;
    case 2: g = c; b = x; break;
    case 3: g = x; b = c; break;
    case 4: r = x; b = c; break;
    default: r = c; b = x; break;
  }
  const double m = v - c;
  return Eigen::Vector3d(r + m, g + m, b + m).cast<float>();
}

}  // namespace

const char* PatternName(Pattern pattern) {
  switch (pattern) {
    case Pattern::kUniform: return "uniform";
    case Pattern::kNoise: return "noise";
    case Pattern::kTiles: return "tiles";
    case Pattern::kStripes: return "stripes";
    case Pattern::kBlotches: return "blotches";
  }
  return "unknown";
}

float ValueNoise(const Eigen::Vector3f& p, uint32_t seed) { return Noise(p, seed); }

float FractalNoise(const Eigen::Vector3f& p, int octaves, uint32_t seed) {
  float sum = 0.0f, amplitude = 1.0f, norm = 0.0f;
  Eigen::Vector3f q = p;
  for (int o = 0; o < octaves; ++o) {
    sum += amplitude * Noise(q, seed + 0x9E3779B9u * uint32_t(o));
    norm += amplitude;
    amplitude *= 0.5f;
    // Doubling plus a shift so octave lattices do not line up.
    q = q * 2.0f + Eigen::Vector3f(17.31f, 5.77f, 11.13f);
  }
  // Value noise rarely reaches +-1; stretch a little so patterns use the range.
  return std::clamp(1.6f * sum / norm, -1.0f, 1.0f);
}

Material RandomMaterial(SurfaceKind kind, Rng* rng) {
  Material m;
  const double u = rng->Uniform();
  switch (kind) {
    case SurfaceKind::kFloor:
      m.pattern = u < 0.4 ? Pattern::kTiles : u < 0.7 ? Pattern::kStripes : u < 0.9 ? Pattern::kNoise : Pattern::kBlotches;
      break;
    case SurfaceKind::kWall:
      m.pattern = u < 0.2 ? Pattern::kUniform : u < 0.5 ? Pattern::kNoise : u < 0.7 ? Pattern::kBlotches
                  : u < 0.85 ? Pattern::kStripes : Pattern::kTiles;
      break;
    case SurfaceKind::kCeiling:
      m.pattern = u < 0.6 ? Pattern::kUniform : Pattern::kNoise;
      break;
    case SurfaceKind::kObject:
      m.pattern = u < 0.15 ? Pattern::kUniform : u < 0.4 ? Pattern::kNoise : u < 0.6 ? Pattern::kTiles
                  : u < 0.8 ? Pattern::kStripes : Pattern::kBlotches;
      break;
  }
  const bool ceiling = kind == SurfaceKind::kCeiling;
  m.color_a = RandomColor(rng, ceiling ? 0.7 : 0.35, ceiling ? 0.95 : 0.9, ceiling ? 0.15 : 0.7);
  m.color_b = RandomColor(rng, 0.1, 0.8, 0.8);
  if (m.pattern == Pattern::kUniform) {
    m.detail_amplitude = 0.0f;
  } else {
    m.detail_amplitude = float(rng->Uniform(0.05, 0.25));
  }
  m.detail_scale_m = float(rng->Uniform(0.05, 0.12));
  m.octaves = rng->UniformInt(2, 3);
  switch (m.pattern) {
    case Pattern::kUniform: m.scale_m = float(rng->Uniform(0.5, 2.0)); break;
    case Pattern::kNoise: m.scale_m = float(rng->Uniform(0.15, 1.0)); break;
    case Pattern::kTiles: m.scale_m = float(rng->Uniform(0.1, 0.6)); break;
    case Pattern::kStripes: m.scale_m = float(rng->Uniform(0.08, 0.4)); break;
    case Pattern::kBlotches: m.scale_m = float(rng->Uniform(0.2, 0.8)); break;
  }
  m.threshold = float(rng->Uniform(-0.2, 0.3));
  m.grout_fraction = float(rng->Uniform(0.03, 0.1));
  Eigen::Vector3f dir(float(rng->Normal()), float(rng->Normal()), float(rng->Normal()));
  m.stripe_dir = dir.norm() > 1e-3f ? Eigen::Vector3f(dir.normalized()) : Eigen::Vector3f::UnitX();
  m.offset = Eigen::Vector3f(float(rng->Uniform(0, 10)), float(rng->Uniform(0, 10)), float(rng->Uniform(0, 10)));
  m.noise_seed = uint32_t(rng->Next() >> 32);
  return m;
}

Eigen::Vector3f EvaluateAlbedo(const Material& m, const Eigen::Vector3f& p_local, const Eigen::Vector3f& n_local) {
  const Eigen::Vector3f p = p_local + m.offset;
  const float inv_scale = 1.0f / m.scale_m;
  Eigen::Vector3f albedo = m.color_a;
  switch (m.pattern) {
    case Pattern::kUniform:
      albedo = m.color_a * (1.0f + 0.02f * Noise(p * inv_scale, m.noise_seed));
      break;
    case Pattern::kNoise: {
      const float t = FractalNoise(p * inv_scale, m.octaves, m.noise_seed);
      albedo = Mix(m.color_a, m.color_b, 0.5f + 0.5f * t);
      break;
    }
    case Pattern::kTiles: {
      // Tiles lie in the plane of the two axes the normal is least aligned with.
      const Eigen::Vector3f an = n_local.cwiseAbs();
      const int skip = an.x() >= an.y() ? (an.x() >= an.z() ? 0 : 2) : (an.y() >= an.z() ? 1 : 2);
      const Eigen::Vector3f q = p * inv_scale;
      int cell[3] = {0, 0, 0};
      float grout_distance = 1.0f;
      for (int k = 0; k < 3; ++k) {
        if (k == skip) continue;
        cell[k] = FastFloor(q[k]);
        const float f = q[k] - float(cell[k]);
        grout_distance = std::min(grout_distance, std::min(f, 1.0f - f));
      }
      const uint32_t h = HashLattice(cell[0], cell[1], cell[2], m.noise_seed);
      const float jitter = 0.85f + 0.3f * float(h & 0xFFFF) / 65535.0f;
      const bool odd = ((cell[0] + cell[1] + cell[2]) & 1) != 0;
      albedo = (odd ? m.color_b : m.color_a) * jitter;
      // Soft grout edge (one texel of smoothing in tile units) limits aliasing.
      const float g = SmoothStep(0.5f * m.grout_fraction, m.grout_fraction, grout_distance);
      albedo = Mix(Eigen::Vector3f(0.15f, 0.15f, 0.15f), albedo, g);
      break;
    }
    case Pattern::kStripes: {
      const float s = Fract(p.dot(m.stripe_dir) * inv_scale);
      const float tri = std::abs(2.0f * s - 1.0f);
      albedo = Mix(m.color_a, m.color_b, SmoothStep(0.35f, 0.65f, tri));
      break;
    }
    case Pattern::kBlotches: {
      const float t = FractalNoise(p * inv_scale, m.octaves, m.noise_seed);
      albedo = Mix(m.color_a, m.color_b, SmoothStep(m.threshold - 0.05f, m.threshold + 0.05f, t));
      break;
    }
  }
  if (m.detail_amplitude > 0.0f) {
    albedo *= 1.0f + m.detail_amplitude * Noise(p * (1.0f / m.detail_scale_m), m.noise_seed ^ 0xA511E9B3u);
  }
  return albedo.cwiseMax(0.0f).cwiseMin(1.0f);
}

}  // namespace tandem::render
