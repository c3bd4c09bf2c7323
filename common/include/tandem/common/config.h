// Reading YAML presets into plain parameter structs.
//
// Libraries define parameter structs with documented defaults and a
// Validate(); executables read presets through ConfigReader, which reports
// wrong types, out-of-range values and unknown keys with the key's full path
// and the file name. Typical use:
//
//   TANDEM_ASSIGN_OR_RETURN(ConfigReader cfg, ConfigReader::FromFile(path));
//   TANDEM_RETURN_IF_ERROR(cfg.Get("voxel_size_m", &opts.voxel_size_m, 1e-4, 1.0));
//   ConfigReader scene = cfg.Section("scene");      // absent -> empty section
//   TANDEM_RETURN_IF_ERROR(scene.Get("num_objects", &opts.num_objects, 0, 64));
//   TANDEM_RETURN_IF_ERROR(cfg.Finish());           // unknown keys are errors
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "tandem/common/status.h"

namespace tandem {

class ConfigReader {
 public:
  static StatusOr<ConfigReader> FromFile(const std::string& path);
  /// `source_name` is used in messages in place of a file name.
  static StatusOr<ConfigReader> FromString(const std::string& yaml, const std::string& source_name);
  ConfigReader(const ConfigReader&);
  ConfigReader& operator=(const ConfigReader&);
  ConfigReader(ConfigReader&&) noexcept;
  ConfigReader& operator=(ConfigReader&&) noexcept;
  ~ConfigReader();

  /// True when the key is present in this section.
  bool Has(const std::string& key) const;

  /// Each Get leaves *value unchanged when the key is absent, and fails when
  /// it has the wrong type or lies outside [min, max].
  Status Get(const std::string& key, double* value, double min, double max);
  Status Get(const std::string& key, float* value, double min, double max);
  Status Get(const std::string& key, int* value, int min, int max);
  Status Get(const std::string& key, bool* value);
  Status Get(const std::string& key, std::string* value);
  /// A string that must be one of `allowed`.
  Status GetChoice(const std::string& key, std::string* value, const std::vector<std::string>& allowed);
  /// A sequence of numbers; `expected_size` < 0 accepts any length.
  Status Get(const std::string& key, std::vector<double>* value, int expected_size = -1);

  /// A nested mapping (empty if absent; an error is reported by Finish if
  /// the key exists but is not a mapping).
  ConfigReader Section(const std::string& key);

  /// Fails naming the first key of this section (and of every section taken
  /// from it) that no Get or Section asked for.
  Status Finish() const;

  /// "file.yaml: key.path" for messages.
  std::string Where(const std::string& key) const;

 private:
  struct Impl;
  explicit ConfigReader(std::shared_ptr<Impl> impl);
  std::shared_ptr<Impl> impl_;
};

}  // namespace tandem
