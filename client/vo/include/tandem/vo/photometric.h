// Photometric model of the VO (DSO, Engel et al. TPAMI 2018, sec. 2.1).
//
// A frame's pixel values relate to scene radiance L by
//   I(x) = G(t * V(x) * L(x)),
// with response G, vignette V and exposure time t. When G and V are known
// (PhotometricCalibration) the input is corrected to I' = G^-1(I) / V, which
// is linear in t * L. What remains unknown is modelled per frame by an affine
// brightness transfer: I'(x) = exp(a) * t * L(x) + b, so between a host
// frame h and a target frame j
//   I_j = exp(a_j - a_h) * (t_j / t_h) * (I_h - b_h) + b_j.
#pragma once

#include <array>
#include <cmath>
#include <string>

#include "tandem/common/camera.h"
#include "tandem/common/image.h"
#include "tandem/common/status.h"

namespace tandem::vo {

/// Per-frame affine brightness parameters (a, b) of the model above.
struct AffineLight {
  double a = 0.0;
  double b = 0.0;
};

/// Affine transfer from host to target, I_target ~= alpha * I_host + beta,
/// given both frames' parameters and exposure times (0 = unknown, ignored).
struct AffineTransfer {
  double alpha = 1.0;
  double beta = 0.0;
};
AffineTransfer TransferFromTo(const AffineLight& host, double exposure_host, const AffineLight& target,
                              double exposure_target);

/// Inverse response and vignette, applied to every input image when given.
class PhotometricCalibration {
 public:
  /// No correction (identity response, no vignette).
  PhotometricCalibration() = default;
  /// Response of the form G(x) = 255 (x/255)^(1/gamma) and vignette
  /// V = 1 - s (1 - cos^4(theta)) for a pinhole camera with focal length
  /// `focal_px` and principal point (cx, cy) on a width x height image (the
  /// renderer's model; s = 0 means no vignette).
  static StatusOr<PhotometricCalibration> FromGammaAndCos4(double gamma, double vignette_strength, int width,
                                                           int height, double focal_px, double cx, double cy);
  /// DSO/TUM-monoVO files: pcalib.txt (256 values of G^-1, in [0, 255]) and
  /// a vignette PNG (8 or 16 bit, normalised to max 1). Either may be "".
  static StatusOr<PhotometricCalibration> FromFiles(const std::string& response_path,
                                                    const std::string& vignette_path);

  bool enabled() const { return has_response_ || !vignette_.empty(); }
  /// The vignette's size (0 x 0 without one).
  int vignette_width() const { return vignette_.width(); }
  int vignette_height() const { return vignette_.height(); }

  /// Brings the vignette into the frames the VO gets, of camera `output`.
  /// A vignette describes the sensor, so a vignette file usually has the
  /// raw image size; when the dataset rectifies (`rectifier`, raw ->
  /// output), a raw-sized vignette is remapped with the same map as the
  /// images (pixels that map outside the sensor keep V = 1). A vignette of
  /// the output size is kept as it is. Any other size is an error naming
  /// the sizes. (The inverse response is applied after rectification: the
  /// bilinear remap mixes G-encoded values, a second-order difference.)
  Status FitVignetteTo(const PinholeCamera& output, const Rectifier* rectifier = nullptr);

  /// I' = G^-1(I) / V, same size as the input. The vignette must have the
  /// input's size: FitVignetteTo checks it once (the run commands call it
  /// through MakeCalibration); here an image of another size gets the
  /// response only.
  ImageF Apply(const ImageF& image) const;

 private:
  bool has_response_ = false;
  std::array<float, 256> inverse_response_{};
  ImageF vignette_;  // empty = none
};

}  // namespace tandem::vo
