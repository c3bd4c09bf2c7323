#include "tandem/net/vo_link.h"

#include <algorithm>
#include <cmath>

namespace tandem::net {

void RecentFrames::Put(size_t frame_index, std::shared_ptr<const ImageRgb> rgb, std::shared_ptr<const DepthMap> depth) {
  std::lock_guard<std::mutex> lock(mutex_);
  entries_.push_back({frame_index, std::move(rgb), std::move(depth)});
  while (entries_.size() > capacity_) entries_.pop_front();
}

bool RecentFrames::Get(size_t frame_index, std::shared_ptr<const ImageRgb>* rgb,
                       std::shared_ptr<const DepthMap>* depth) const {
  std::lock_guard<std::mutex> lock(mutex_);
  for (auto it = entries_.rbegin(); it != entries_.rend(); ++it) {
    if (it->index == frame_index) {
      *rgb = it->rgb;
      *depth = it->depth;
      return true;
    }
  }
  return false;
}

namespace {

ImageRgb GrayToRgb(const ImageF& gray) {
  ImageRgb rgb(gray.width(), gray.height());
  for (size_t p = 0; p < gray.size(); ++p) {
    const auto v = uint8_t(std::clamp(std::lround(gray.data()[p]), 0L, 255L));
    rgb.data()[p] = {v, v, v};
  }
  return rgb;
}

// Median of VO depth / sensor depth over the sparse points that have both.
double SparseRatio(const DepthMap& sensor, const std::vector<vo::SparseDepthPoint>& sparse, int min_matches) {
  std::vector<double> r;
  for (const vo::SparseDepthPoint& p : sparse) {
    const int x = int(std::lround(p.u)), y = int(std::lround(p.v));
    if (!sensor.inside(x, y) || !(p.depth > 0)) continue;
    const float d = sensor(x, y);
    if (IsValidDepth(d)) r.push_back(double(p.depth) / d);
  }
  if (int(r.size()) < min_matches) return 0;
  std::nth_element(r.begin(), r.begin() + r.size() / 2, r.end());
  return r[r.size() / 2];
}

}  // namespace

void LinkVisualOdometry(vo::VisualOdometry* vo, MappingClient* client, std::shared_ptr<const RecentFrames> frames,
                        const VoLinkOptions& options) {
  // Ratios of recent keyframes; touched only on the VO's mapping thread.
  auto ratios = std::make_shared<std::deque<double>>();
  auto map_index = std::make_shared<int>(0);  // of the last message; mapping thread only
  vo->SetKeyframeCallback([client, frames, options, ratios, map_index](const vo::KeyframeMessage& m) {
    if (m.map_index != *map_index) {
      // A reset: a new map in its own frame, so a new session. The depth
      // scale of the old map means nothing in the new one either.
      *map_index = m.map_index;
      ratios->clear();
      client->StartNewSession(options.next_session ? options.next_session(m.map_index + 1) : NextSession{});
    }
    KeyframeUpload kf;
    kf.id = uint64_t(m.keyframe_id);
    kf.timestamp = m.timestamp;
    kf.T_world_cam = m.T_world_cam;
    kf.affine_a = m.light.a;
    kf.affine_b = m.light.b;
    double depth_sum = 0;
    size_t depth_count = 0;
    for (const vo::SparseDepthPoint& p : m.sparse_depth) {
      if (std::isfinite(p.depth) && p.depth > 0) {
        depth_sum += double(p.depth);
        ++depth_count;
      }
    }
    kf.mean_sparse_depth = depth_count > 0 ? depth_sum / double(depth_count) : 0.0;
    std::shared_ptr<const ImageRgb> rgb;
    std::shared_ptr<const DepthMap> depth;
    if (!frames || !frames->Get(m.frame_index, &rgb, &depth)) rgb.reset();
    kf.image = rgb ? rgb : std::make_shared<const ImageRgb>(GrayToRgb(m.image));
    if (options.send_sensor_depth && depth && !depth->empty()) {
      const double r = SparseRatio(*depth, m.sparse_depth, options.min_scale_matches);
      if (r > 0) {
        ratios->push_back(r);
        while (int(ratios->size()) > options.scale_window) ratios->pop_front();
      }
      if (!ratios->empty()) {
        std::vector<double> sorted(ratios->begin(), ratios->end());
        std::nth_element(sorted.begin(), sorted.begin() + sorted.size() / 2, sorted.end());
        const float scale = float(sorted[sorted.size() / 2]);
        DepthMap scaled(depth->width(), depth->height(), 0.0f);
        for (size_t p = 0; p < depth->size(); ++p) {
          const float d = depth->data()[p];
          if (IsValidDepth(d)) scaled.data()[p] = d * scale;
        }
        kf.sensor_depth = std::make_shared<const DepthMap>(std::move(scaled));
      }
    }
    if (options.on_keyframe_message) options.on_keyframe_message(m);
    if (options.on_keyframe) options.on_keyframe(kf.id);
    client->AddKeyframe(std::move(kf));
    client->Marginalize(std::vector<uint64_t>(m.marginalized_ids.begin(), m.marginalized_ids.end()));
    std::vector<WindowMemberPose> members;
    members.reserve(m.window.size());
    for (const vo::WindowMember& w : m.window) {
      members.push_back({uint64_t(w.keyframe_id), w.T_world_cam, w.light.a, w.light.b});
    }
    client->UpdateWindow(std::move(members));
  });
  client->SetDepthCallback([vo](uint64_t keyframe_id, const SE3& T_world_render, DepthMap depth) {
    // The server renders at the keyframe's pose as it last knew it; the VO
    // warps it into its current reference when that has moved on.
    vo->SetDenseDepth(int(keyframe_id), T_world_render, std::move(depth));
  });
}

}  // namespace tandem::net
