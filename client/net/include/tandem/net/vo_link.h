// Wiring the client VO to the mapping service: every KeyframeMessage of
// the VO becomes a keyframe upload (once), a window update and a
// marginalisation notice; every RenderedDepth coming back becomes the VO's
// dense depth for that keyframe (VisualOdometry::SetDenseDepth, keyframe
// frame, VO scale). Nothing here waits for the network: the VO's threads
// only copy into the client's bounded queues.
//
// A tracking reset starts a new map (KeyframeMessage::map_index): its
// world frame and scale have nothing to do with the previous one's, so
// fusing both into one TSDF would overlay two unrelated reconstructions.
// The first keyframe of map N (N = 2, 3, ...) therefore goes to a new
// session (MappingClient::StartNewSession): the previous map's session is
// finished and saved as it was, and stays a map of its own.
#pragma once

#include <deque>
#include <functional>
#include <memory>
#include <mutex>

#include "tandem/common/image.h"
#include "tandem/net/mapping_client.h"
#include "tandem/vo/visual_odometry.h"

namespace tandem::net {

/// The colour image and sensor depth of the last few frames the app fed to
/// the VO, by frame index (keyframes are chosen among recent frames).
/// Thread-safe.
class RecentFrames {
 public:
  explicit RecentFrames(size_t capacity = 64) : capacity_(capacity) {}
  void Put(size_t frame_index, std::shared_ptr<const ImageRgb> rgb, std::shared_ptr<const DepthMap> depth);
  /// False when the frame is no longer (or was never) held.
  bool Get(size_t frame_index, std::shared_ptr<const ImageRgb>* rgb, std::shared_ptr<const DepthMap>* depth) const;

 private:
  struct Entry {
    size_t index;
    std::shared_ptr<const ImageRgb> rgb;
    std::shared_ptr<const DepthMap> depth;
  };
  size_t capacity_;
  mutable std::mutex mutex_;
  std::deque<Entry> entries_;
};

struct VoLinkOptions {
  /// Send the frames' sensor depth with the keyframes (RGB-D datasets). It is
  /// rescaled to VO scale by the median ratio to the VO's sparse depths
  /// (over the last `scale_window` keyframes) before it is sent.
  bool send_sensor_depth = false;
  int scale_window = 10;
  int min_scale_matches = 20;  ///< sparse points with sensor depth needed for a ratio
  /// Optional: called (on the VO's mapping thread) with each message's newest keyframe id.
  std::function<void(uint64_t keyframe_id)> on_keyframe;
  /// Optional: called (on the VO's mapping thread) with each whole message,
  /// before it is queued (evaluation tools map keyframe ids to frames).
  std::function<void(const vo::KeyframeMessage& message)> on_keyframe_message;
  /// Optional: how the session of map number N (2, 3, ...: after N - 1
  /// resets) is opened; called on the VO's mapping thread before the map's
  /// first keyframe is queued. Null: a new session "<client_name>-N".
  std::function<NextSession(int map_number)> next_session;
};

/// Sets the VO's keyframe callback and the client's depth callback. `vo`,
/// `client` and `frames` must outlive the VO's threads (VisualOdometry::Finish).
void LinkVisualOdometry(vo::VisualOdometry* vo, MappingClient* client, std::shared_ptr<const RecentFrames> frames,
                        const VoLinkOptions& options = {});

}  // namespace tandem::net
