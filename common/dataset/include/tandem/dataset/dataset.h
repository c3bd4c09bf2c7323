// Readers for image sequences: EuRoC (ASL layout), TUM RGB-D (also ICL-NUIM),
// the project's own synthetic layout, and (in tandem_dataset_live) a live
// camera. Every reader delivers undistorted pinhole frames: EuRoC frames are
// rectified on load (e.g. 752x480 radial-tangential -> 640x480 pinhole, as
// TANDEM does); the others are pinhole already.
//
// Errors (missing or corrupt files) come back as a Status naming the path.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "tandem/common/camera.h"
#include "tandem/common/image.h"
#include "tandem/common/io.h"
#include "tandem/common/status.h"

namespace tandem {

/// One frame of a sequence.
struct Frame {
  size_t index = 0;        // position in the sequence
  double timestamp = 0.0;  // seconds
  ImageRgb rgb;            // grey sources replicate the grey value
  ImageF gray;             // luma in [0, 255]
  DepthMap depth;          // empty when the source has no depth
  bool has_pose = false;   // ground truth, when the source has it
  SE3 T_world_cam;
  double exposure = 0.0;   // relative exposure/gain, 0 when unknown
};

/// A recorded sequence with random access.
class Dataset {
 public:
  virtual ~Dataset() = default;
  /// "euroc", "tum" or "synthetic".
  virtual std::string kind() const = 0;
  virtual const std::string& root() const = 0;
  /// Intrinsics of the frames Load() delivers.
  virtual const PinholeCamera& camera() const = 0;
  virtual size_t size() const = 0;
  virtual double timestamp(size_t i) const = 0;
  virtual StatusOr<Frame> Load(size_t i) const = 0;
  /// Ground-truth camera poses (T_world_cam), possibly at other time stamps
  /// than the frames; empty when the dataset has none.
  virtual const Trajectory& ground_truth() const = 0;
  /// The map from raw sensor images to the frames Load returns (EuRoC:
  /// 752x480 radial-tangential -> 640x480 pinhole); null when frames are
  /// the files' pixels as they are.
  virtual const Rectifier* rectifier() const { return nullptr; }
};

struct EurocOptions {
  std::string camera = "cam0";
  /// Rectified output size (TANDEM: 640x480).
  int width = 640;
  int height = 480;
  RectifyPolicy policy = RectifyPolicy::kCrop;
};

struct TumOptions {
  /// TUM RGB-D stores no intrinsics; ICL-NUIM: fx 481.2, fy -480, cx 319.5, cy 239.5.
  PinholeCamera camera{525.0, 525.0, 319.5, 239.5, 640, 480};
  double depth_scale = 5000.0;
  /// Depth frames farther than this from an image's time stamp are not used.
  double max_depth_time_diff_s = 0.02;
};

/// `root` is the folder holding `mav0/`. Ground truth comes from
/// mav0/state_groundtruth_estimate0/data.csv when present (body poses,
/// turned into camera poses with the camera's T_BS).
StatusOr<std::unique_ptr<Dataset>> OpenEuroc(const std::string& root, const EurocOptions& options = {});
/// `root` holds rgb.txt and optionally depth.txt and groundtruth.txt.
StatusOr<std::unique_ptr<Dataset>> OpenTum(const std::string& root, const TumOptions& options = {});
/// The renderer's layout: sequence.yaml, rgb.txt, depth.txt, groundtruth.txt,
/// exposure.txt, rgb/, depth/, mesh.ply.
StatusOr<std::unique_ptr<Dataset>> OpenSynthetic(const std::string& root);
/// Picks the reader from the folder's layout (mav0/ -> EuRoC,
/// sequence.yaml -> synthetic, rgb.txt -> TUM with `tum` options).
StatusOr<std::unique_ptr<Dataset>> OpenDataset(const std::string& root, const TumOptions& tum = {});

/// Reads a calibration file of the EuRoC/Kalibr kind (sensor.yaml:
/// resolution, intrinsics, distortion_model, distortion_coefficients, T_BS).
struct EurocCameraCalibration {
  DistortedCamera camera;
  SE3 T_body_cam;
};
StatusOr<EurocCameraCalibration> ReadEurocSensorYaml(const std::string& path);

/// Sequential access to frames, for recorded and live sources alike.
class FrameSource {
 public:
  virtual ~FrameSource() = default;
  virtual const PinholeCamera& camera() const = 0;
  /// As Dataset::rectifier(): raw sensor images -> the frames Next gives
  /// (null when frames are the sensor's pixels, or the source does not say).
  virtual const Rectifier* rectifier() const { return nullptr; }
  /// The next frame; false at the end of the sequence.
  virtual StatusOr<bool> Next(Frame* frame) = 0;
};

/// Plays a Dataset from `first` to `last` (exclusive; SIZE_MAX = the end).
std::unique_ptr<FrameSource> MakeDatasetSource(std::shared_ptr<const Dataset> dataset, size_t first = 0,
                                               size_t last = SIZE_MAX);

}  // namespace tandem
