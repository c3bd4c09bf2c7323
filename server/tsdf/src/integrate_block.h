// Part of tsdf_map.cpp, included twice: in the default target and again
// under "#pragma GCC target(\"avx2\")" in namespace avx2 (no include guard).
// The per-block voxel update of TsdfMap::Integrate.

// The projective update of every voxel of block b (Curless and Levoy's
// running average, weights capped), in packets of 4 rows of voxels: lane l
// holds row y0 + l of a z slice and steps along x. Every lane performs the
// scalar update's IEEE operations in its order: the row start transformed
// (Eigen's product), then the x step added x times; nearest pixel (lround);
// 1 / (w + 1) by division. march: the block's ray-cast copy of the
// distances; halo[d] (d = 1..7: the block b - d, d in {0, 1}^3; null where
// unallocated): the arrays whose halos hold this block's first voxel
// layers, kept equal too (no other block writes those entries). True when
// a voxel changed.
inline bool IntegrateBlock(const FrameView& f, const BlockIndex& b, Voxel* vox, float* march, float* const halo[8]) {
  const Vec3f origin(b.x * f.block_size + 0.5f * f.voxel_size, b.y * f.block_size + 0.5f * f.voxel_size,
                     b.z * f.block_size + 0.5f * f.voxel_size);
  const Vec3f step = f.R_cw.col(0) * f.voxel_size;
  const F4 v_step_x = Splat(step.x()), v_step_y = Splat(step.y()), v_step_z = Splat(step.z());
  const F4 v_fx = Splat(f.fx), v_fy = Splat(f.fy), v_cx = Splat(f.cx), v_cy = Splat(f.cy);
  const F4 v_dmin = Splat(f.min_depth), v_dmax = Splat(f.max_depth), v_trunc = Splat(f.truncation);
  const F4 v_neg_trunc = Splat(-f.truncation), v_max_w = Splat(f.max_weight), v_one = Splat(1.0f);
  const F4 v_neg_half = Splat(-0.5f), v_u_end = Splat(float(f.width) - 0.5f), v_v_end = Splat(float(f.height) - 0.5f);
  const F4 v_zero = Splat(0.0f), v_finite = Splat(std::numeric_limits<float>::max());
  const int width = f.width;
  const float* const depth = f.depth;
  const Rgb8* const color = f.color;
  I4 any = {};
  for (int z = 0; z < kBlockSize; ++z) {
    for (int y0 = 0; y0 < kBlockSize; y0 += kLanes) {
      F4 px, py, pz;
      Voxel* row[kLanes];
      float* march_row[kLanes];
      for (int l = 0; l < kLanes; ++l) {
        const Vec3f row_w = origin + Vec3f(0, (y0 + l) * f.voxel_size, z * f.voxel_size);
        const Vec3f pc = f.R_cw * row_w + f.t_cw;
        px[l] = pc.x();
        py[l] = pc.y();
        pz[l] = pc.z();
        row[l] = vox + VoxelLinearIndex(0, y0 + l, z);
        march_row[l] = march + MarchIndex(0, y0 + l, z);
      }
      for (int x = 0; x < kBlockSize; ++x, px += v_step_x, py += v_step_y, pz += v_step_z) {
        const F4 inv_z = v_one / pz;
        const F4 au = v_fx * px * inv_z + v_cx, av = v_fy * py * inv_z + v_cy;
        // PixelIndex: lround(a) in [0, n) exactly when -0.5 < a < n - 0.5.
        I4 m = ~(pz < v_dmin) & (au > v_neg_half) & (au < v_u_end) & (av > v_neg_half) & (av < v_v_end);
        if (!Any(m)) continue;
        const I4 u = Round(au), v = Round(av);
        int pixel[kLanes];
        F4 d = v_zero;
        for (int l = 0; l < kLanes; ++l) {
          pixel[l] = m[l] ? v[l] * width + u[l] : 0;
          if (m[l]) d[l] = depth[pixel[l]];
        }
        // IsValidDepth (finite, > 0) and the depth range.
        const F4 sdf = d - pz;
        m &= (d > v_zero) & (d <= v_finite) & ~(d < v_dmin) & ~(d > v_dmax) & ~(sdf < v_neg_trunc);
        if (!Any(m)) continue;
        const F4 tsdf = Min(sdf, v_trunc);
        F4 w, s, r, g, bl, cr, cg, cb;
        for (int l = 0; l < kLanes; ++l) {
          const Voxel& vx = row[l][x];
          w[l] = vx.weight;
          s[l] = vx.sdf;
          if (color) {
            r[l] = float(vx.r);
            g[l] = float(vx.g);
            bl[l] = float(vx.b);
            const Rgb8 c = color[pixel[l]];
            cr[l] = float(c.r);
            cg[l] = float(c.g);
            cb[l] = float(c.b);
          }
        }
        const F4 inv = v_one / (w + v_one);
        const F4 new_s = (w * s + tsdf) * inv;
        const F4 new_w = Min(w + v_one, v_max_w);
        I4 new_r = {}, new_g = {}, new_b = {};
        if (color) {
          new_r = Round((w * r + cr) * inv);
          new_g = Round((w * g + cg) * inv);
          new_b = Round((w * bl + cb) * inv);
        }
        for (int l = 0; l < kLanes; ++l) {
          if (!m[l]) continue;
          Voxel& vx = row[l][x];
          vx.sdf = new_s[l];
          march_row[l][x] = new_s[l];  // the weight is now > 0
          const int y = y0 + l, border = (x == 0) | ((y == 0) << 1) | ((z == 0) << 2);
          for (int d = border; d != 0; d = (d - 1) & border) {
            if (halo[d])
              halo[d][MarchIndex(d & 1 ? kBlockSize : x, d & 2 ? kBlockSize : y, d & 4 ? kBlockSize : z)] = new_s[l];
          }
          if (color) {
            vx.r = uint8_t(new_r[l]);
            vx.g = uint8_t(new_g[l]);
            vx.b = uint8_t(new_b[l]);
          }
          vx.weight = new_w[l];
        }
        any |= m;
      }
    }
  }
  return Any(any);
}
