// Part of tsdf_map.cpp, included twice: in the default target and again
// under "#pragma GCC target(\"avx2\")" in namespace avx2 (no include guard).
// Lane-by-lane operations on the packets F4 / I4 and F8 / I8 (GCC/Clang
// vector types; Mask<F> is the mask type of F).

template <typename F>
inline F SplatAs(float v) {
  return F{} + v;
}
// mask ? a : b, lane by lane.
template <typename F>
inline F Select(Mask<F> mask, F a, F b) {
  return F((Mask<F>(a) & mask) | (Mask<F>(b) & ~mask));
}
// std::min / std::max, lane by lane (the same operand returned on ties).
template <typename F>
inline F Min(F a, F b) {
  return Select<F>(b < a, b, a);
}
template <typename F>
inline F Max(F a, F b) {
  return Select<F>(a < b, b, a);
}
template <typename F>
inline F Abs(F v) {
  return F(Mask<F>(v) & 0x7fffffff);
}
// FloorToInt, lane by lane.
template <typename F>
inline Mask<F> Floor(F v) {
  const Mask<F> i = __builtin_convertvector(v, Mask<F>);
  return i + Mask<F>(__builtin_convertvector(i, F) > v);
}
// RoundNonNegative, lane by lane (any value where a lane is out of range).
template <typename F>
inline Mask<F> Round(F a) {
  const Mask<F> i = __builtin_convertvector(a, Mask<F>);
  return i - Mask<F>(a - __builtin_convertvector(i, F) >= 0.5f);
}
template <typename I>
inline bool Any(I m) {
  int any = 0;
  for (size_t l = 0; l < sizeof(I) / sizeof(int32_t); ++l) any |= m[l];
  return any != 0;
}
#if defined(__x86_64__)
// The lanes' sign bits in one instruction (masks are 0 or -1 per lane).
inline bool Any(I4 m) { return __builtin_ia32_movmskps(F4(m)) != 0; }
#if defined(__AVX__)
inline bool Any(I8 m) { return __builtin_ia32_movmskps256(F8(m)) != 0; }
#endif
#endif
// The ray-cast's step rules, in metres along the ray, lane by lane
// (raycast.cu repeats them). t advances by the sampled distance to the
// surface: the voxels hold projective distances truncated at `trunc`, so a
// positive sample s says the surface is at least about min(s, trunc) ahead;
// a step of that size lands before it or just behind it (inside the band,
// where the zero crossing is then found). At least half a voxel, so the
// march ends.
template <typename F>
inline F SampleStep(F sdf, F half_vs, F trunc) {
  return Select<F>(sdf > 0.0f, Max(Min(sdf, trunc), half_vs), half_vs);
}
// Where the trilinear sample failed (one of its 8 voxels unallocated or
// unobserved), the voxel holding the point (its ray-cast distance: NaN where
// unobserved or unallocated), if observed and in front of the surface,
// bounds the distance the same way less its centre's offset (at most 0.87
// voxel); else half a voxel.
template <typename F>
inline F FailedSampleStep(F holder_sdf, F vs, F half_vs, F trunc) {
  return Select<F>(holder_sdf > 0.0f, Max(Min(holder_sdf, trunc) - vs, half_vs), half_vs);
}
