// Part of tsdf_map.cpp, included twice: in the default target and again
// under "#pragma GCC target(\"avx2\")" in namespace avx2 (no include guard).
// The ray-cast's march (TsdfMap::Raycast), generic in the packet type.

// Ray-casts the tile rows [ty0, ty1). Rays go in packets, one ray per lane
// of F (4 lanes with SSE, 8 with AVX2): a ray's march is one long chain of
// dependent steps (position -> block -> voxels -> sdf -> next position),
// and separate rays' chains interleaved in scalar code hardly overlap
// (every mispredicted branch of one ray stalls the others). A packet's
// arithmetic is one instruction stream for all its rays; block lookups and
// voxel loads are per lane. Every lane performs exactly the IEEE operations
// of the scalar march, in the same order, so each ray's steps and result
// are the ones it would get alone. Rays come tile by tile (neighbouring
// rays read the same voxels, which then stay in the nearest cache); a lane
// whose ray ends takes the next ray of the stream. Colour and normals come
// after the march, from the list of hits: they read the voxels, not the
// march's distances, and the list lets the voxels of hits a few places
// ahead be fetched while one is sampled.
template <typename F>
inline __attribute__((always_inline)) void MarchTileRows(const MarchView& m, VoxelReader& reader, size_t ty0,
                                                         size_t ty1) {
  using I = Mask<F>;
  constexpr int kN = int(sizeof(F) / sizeof(float));
  struct Hit {
    int x, y;
    Vec3f g;  // grid coordinates of the surface point (p / voxel - 0.5)
  };
  const int kTile = m.tile;
  // At most one hit per ray of these rows: reserved once, so the list is
  // never copied while it grows.
  std::vector<Hit> hits;
  hits.reserve((ty1 - ty0) * size_t(kTile) * size_t(m.width));

  // The stream of rays: tiles of [ty0, ty1) row by row, each tile's pixels
  // row by row, skipping tiles that no block covers.
  size_t stream_ty = ty0;
  int stream_tx = 0, stream_i = 0;
  auto next_ray = [&](int* x, int* y, float* t_start) -> bool {
    for (; stream_ty < ty1; ++stream_ty, stream_tx = 0) {
      const float* start_row = m.tile_start + stream_ty * size_t(m.tiles_x);
      const int y0 = int(stream_ty) * kTile, tile_h = std::min(m.height, y0 + kTile) - y0;
      for (; stream_tx < m.tiles_x; ++stream_tx, stream_i = 0) {
        if (start_row[stream_tx] == m.none) continue;
        const int x0 = stream_tx * kTile, tile_w = std::min(m.width, x0 + kTile) - x0;
        if (stream_i < tile_w * tile_h) {
          *x = x0 + stream_i % tile_w;
          *y = y0 + stream_i / tile_w;
          *t_start = start_row[stream_tx];
          ++stream_i;
          return true;
        }
      }
    }
    return false;
  };

  const float max_depth = m.max_depth;
  auto finish_ray = [&](int x, int y, const Vec3f& dir, float hit) {
    if (hit <= 0) return;
    m.out->depth(x, y) = hit;
    if (!m.color && !m.normals) return;
    const Vec3f p = m.o + dir * hit;
    hits.push_back(Hit{x, y, p * (1.0f / m.voxel_size) - Vec3f::Constant(0.5f)});
  };

  struct Packet {
    F dx, dy, dz;  // world direction per unit of z-depth
    F len, skip_past;
    F t, prev_t, prev_sdf;  // t: z-depth of the next sample
    I has_prev, guard;
  } k;  // lanes' ray state
  I live_mask = {};  // lanes with a ray: -1, else 0
  int px[kN], py[kN];
  Vec3f dir[kN];
  I held_x, held_y, held_z;   // the block holding the lane's last position
  const float* held_sdf[kN];  // its ray-cast distances (null: unallocated)
  auto start_lane = [&](int l) {
    float t_start;
    const bool live = next_ray(&px[l], &py[l], &t_start);
    live_mask[l] = live ? -1 : 0;
    if (!live) return;
    const Vec3f ray_c(m.ray_x[size_t(px[l])], (float(py[l]) - m.cy) / m.fy, 1.0f);
    const float len = ray_c.norm();
    dir[l] = m.R * ray_c;
    k.dx[l] = dir[l].x();
    k.dy[l] = dir[l].y();
    k.dz[l] = dir[l].z();
    k.len[l] = len;
    k.skip_past[l] = 1e-4f / len;
    k.t[l] = t_start;
    k.prev_t[l] = 0;
    k.prev_sdf[l] = 0;
    k.has_prev[l] = 0;
    k.guard[l] = 0;
    held_x[l] = held_y[l] = held_z[l] = INT32_MIN;  // no block has it
    held_sdf[l] = nullptr;
  };
  int num_live = 0;
  for (int l = 0; l < kN; ++l) {
    start_lane(l);
    num_live += live_mask[l] != 0;
  }

  const F o_x = SplatAs<F>(m.o.x()), o_y = SplatAs<F>(m.o.y()), o_z = SplatAs<F>(m.o.z());
  const F v_bs = SplatAs<F>(m.block_size), v_inv_vs = SplatAs<F>(1.0f / m.voxel_size), v_half = SplatAs<F>(0.5f),
          v_one = SplatAs<F>(1.0f);
  const F v_trunc = SplatAs<F>(m.truncation), v_half_vs = SplatAs<F>(0.5f * m.voxel_size),
          v_max = SplatAs<F>(max_depth), v_vs = SplatAs<F>(m.voxel_size);
  // The 8 distances of each lane's cell; lanes that jump or fail leave
  // theirs as they were (finite or NaN): their sum is computed with the
  // others' and masked out.
  F sdf[8] = {};
  while (num_live > 0) {
    // The march ends past max_depth (or after a guard's worth of steps):
    // the guard counts the steps taken before max_depth, lane by lane, and
    // a lane whose ray ends takes the next ray, which is checked the same way.
    const I in_range = k.t < v_max;
    k.guard -= in_range & live_mask;  // + 1 where live and before max_depth
    const I ended = live_mask & ~(in_range & (k.guard < 100000));
    if (Any(ended)) {
      for (int l = 0; l < kN; ++l) {
        if (!ended[l]) continue;
        do {
          start_lane(l);  // a ray that ends here hit nothing
          num_live -= live_mask[l] == 0;
        } while (live_mask[l] && !(k.t[l] < max_depth && ++k.guard[l] < 100000));
      }
    }
    if (num_live == 0) break;
    // Position, its block, the trilinear cell, the voxel holding it.
    const F p_x = o_x + k.dx * k.t, p_y = o_y + k.dy * k.t, p_z = o_z + k.dz * k.t;
    const I b_x = Floor(p_x / v_bs), b_y = Floor(p_y / v_bs), b_z = Floor(p_z / v_bs);
    const F q_x = p_x * v_inv_vs, q_y = p_y * v_inv_vs, q_z = p_z * v_inv_vs;
    const F g_x = q_x - v_half, g_y = q_y - v_half, g_z = q_z - v_half;
    const I c_x = Floor(g_x), c_y = Floor(g_y), c_z = Floor(g_z);

    // Lanes whose position left the block they hold, lanes whose cell's
    // lowest corner lies in another block than the position (the first half
    // voxel of a block), and the cell's place in its block's array.
    const I moved = (b_x != held_x) | (b_y != held_y) | (b_z != held_z);
    const I cb_x = c_x >> 3, cb_y = c_y >> 3, cb_z = c_z >> 3;
    const I cell_away = (cb_x != b_x) | (cb_y != b_y) | (cb_z != b_z);
    const I cell_at = (c_x & 7) + kMarchSide * ((c_y & 7) + kMarchSide * (c_z & 7));
    held_x = b_x;
    held_y = b_y;
    held_z = b_z;

    // Per lane: what this step is (jump over an empty block, a trilinear
    // sample, or a failed one) and the distances it reads.
    I jump = {}, failed = {}, jump_scale = {}, lo_x = {}, lo_y = {}, lo_z = {};
    F holder_sdf = SplatAs<F>(std::numeric_limits<float>::quiet_NaN());
    for (int l = 0; l < kN; ++l) {
      if (!live_mask[l]) continue;
      const BlockIndex blk{b_x[l], b_y[l], b_z[l]};
      if (moved[l]) held_sdf[l] = reader.MarchBlock(blk);  // a new block on this ray: look it up once
      if (!held_sdf[l]) {
        // Jump to where the ray leaves this empty block (or its
        // superblock, when that is empty too: an allocated block's never is).
        const BlockIndex super = SuperblockOf(blk);
        const bool super_empty = reader.SuperblockEmpty(super);
        const int scale = super_empty ? kSuperblockSize : 1;
        const BlockIndex lo = super_empty ? BlockIndex{super.x * scale, super.y * scale, super.z * scale} : blk;
        jump[l] = -1;
        jump_scale[l] = scale;
        lo_x[l] = lo.x;
        lo_y[l] = lo.y;
        lo_z[l] = lo.z;
        continue;
      }
      const float* cell_blk = cell_away[l] ? reader.MarchBlock({cb_x[l], cb_y[l], cb_z[l]}) : held_sdf[l];
      if (!cell_blk) {
        // Typically just inside a block entered from an empty one (the
        // sample reaches back into it): the voxel holding p says how far.
        failed[l] = -1;
        holder_sdf[l] = reader.MarchAt(FloorToInt(q_x[l]), FloorToInt(q_y[l]), FloorToInt(q_z[l]));
        continue;
      }
      const float* base = cell_blk + cell_at[l];
      for (int c = 0; c < 8; ++c) sdf[c][l] = base[MarchIndex(c & 1, (c >> 1) & 1, (c >> 2) & 1)];
    }

    // Jumps: the nearest exit face of the empty block or superblock.
    F t_exit = v_max;
    {
      const F* d[3] = {&k.dx, &k.dy, &k.dz};
      const F* oo[3] = {&o_x, &o_y, &o_z};
      const I* lo[3] = {&lo_x, &lo_y, &lo_z};
      for (int a = 0; a < 3; ++a) {
        const I usable = ~(Abs(*d[a]) < SplatAs<F>(1e-12f));
        const I face_i = *lo[a] + (jump_scale & (*d[a] > SplatAs<F>(0.0f)));
        const F face = __builtin_convertvector(face_i, F) * v_bs;
        t_exit = Select(usable, Min(t_exit, (face - *oo[a]) / *d[a]), t_exit);
      }
    }
    const F t_jump = Max(t_exit, k.t) + k.skip_past;
    // Samples: trilinear weights and sums in the scalar order,
    // (wx * wy) * wz and k = 0..7.
    const F a_x = g_x - __builtin_convertvector(c_x, F), a_y = g_y - __builtin_convertvector(c_y, F),
            a_z = g_z - __builtin_convertvector(c_z, F);
    const F wx[2] = {v_one - a_x, a_x}, wy[2] = {v_one - a_y, a_y}, wz[2] = {v_one - a_z, a_z};
    F s = SplatAs<F>(0.0f);
    for (int c = 0; c < 8; ++c) s += wx[c & 1] * wy[(c >> 1) & 1] * wz[(c >> 2) & 1] * sdf[c];
    // A NaN sum: one of the 8 voxels is unobserved, a failed sample too.
    // The voxel holding p is the cell's corner floor(q) - c.
    const I unobserved = ~(jump | failed) & (s != s);
    if (Any(unobserved)) {
      const I k_x = Floor(q_x) - c_x, k_y = Floor(q_y) - c_y, k_z = Floor(q_z) - c_z;
      for (int l = 0; l < kN; ++l) {
        if (unobserved[l]) holder_sdf[l] = sdf[(k_x[l] & 1) | ((k_y[l] & 1) << 1) | ((k_z[l] & 1) << 2)][l];
      }
      failed |= unobserved;
    }
    const F t_failed = k.t + FailedSampleStep(holder_sdf, v_vs, v_half_vs, v_trunc) / k.len;
    const I sampled = ~(jump | failed);
    const I hit = sampled & k.has_prev & (k.prev_sdf > SplatAs<F>(0.0f)) & (s <= SplatAs<F>(0.0f));
    const F t_hit = k.prev_t + (k.t - k.prev_t) * k.prev_sdf / (k.prev_sdf - s);
    const F t_sampled = k.t + SampleStep(s, v_half_vs, v_trunc) / k.len;
    k.prev_t = Select(sampled, k.t, k.prev_t);
    k.prev_sdf = Select(sampled, s, k.prev_sdf);
    k.has_prev = sampled;
    k.t = Select(jump, t_jump, Select(failed, t_failed, t_sampled));
    const I done = live_mask & hit;
    if (Any(done)) {
      for (int l = 0; l < kN; ++l) {
        if (!done[l]) continue;
        finish_ray(px[l], py[l], dir[l], t_hit[l]);
        start_lane(l);
        num_live -= live_mask[l] == 0;
      }
    }
  }

  constexpr size_t kAhead = 16;
  for (size_t i = 0; i < hits.size(); ++i) {
    if (i + kAhead < hits.size()) reader.PrefetchCell(hits[i + kAhead].g);
    const Hit& h = hits[i];
    if (m.color) {
      F4 rgb;
      if (reader.SampleColor(h.g, &rgb)) {
        // std::clamp to [0, 255], then lround.
        const I4 c = Round(Select<F4>(rgb < 0.0f, Splat(0.0f), Select<F4>(255.0f < rgb, Splat(255.0f), rgb)));
        m.out->color(h.x, h.y) = Rgb8{uint8_t(c[0]), uint8_t(c[1]), uint8_t(c[2])};
      }
    }
    if (m.normals) {
      Vec3f n;
      bool ok = true;
      for (int a = 0; a < 3 && ok; ++a) {
        Vec3f e = Vec3f::Zero();
        e[a] = 0.5f;
        float sp = 0, sm = 0;
        ok = reader.Sample(h.g + e, &sp, nullptr) && reader.Sample(h.g - e, &sm, nullptr);
        n[a] = sp - sm;
      }
      if (ok && n.norm() > 0) m.out->normals_world(h.x, h.y) = n.normalized();
    }
  }
}
