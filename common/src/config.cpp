#include "tandem/common/config.h"

#include <yaml-cpp/yaml.h>

#include <cmath>
#include <fstream>
#include <set>
#include <sstream>

namespace tandem {

struct ConfigReader::Impl {
  YAML::Node node;
  std::string source;
  std::string prefix;  // "a.b." for nested sections
  std::set<std::string> used;
  std::vector<std::shared_ptr<Impl>> children;
  std::string not_a_map;  // set when this section exists but is not a mapping
};

ConfigReader::ConfigReader(std::shared_ptr<Impl> impl) : impl_(std::move(impl)) {}
ConfigReader::ConfigReader(const ConfigReader&) = default;
ConfigReader& ConfigReader::operator=(const ConfigReader&) = default;
ConfigReader::ConfigReader(ConfigReader&&) noexcept = default;
ConfigReader& ConfigReader::operator=(ConfigReader&&) noexcept = default;
ConfigReader::~ConfigReader() = default;

StatusOr<ConfigReader> ConfigReader::FromString(const std::string& yaml, const std::string& source_name) {
  auto impl = std::make_shared<Impl>();
  impl->source = source_name;
  try {
    impl->node = YAML::Load(yaml);
  } catch (const YAML::Exception& e) {
    return InvalidArgument(source_name + ": not valid YAML: " + e.what());
  }
  if (impl->node.IsNull()) impl->node = YAML::Node(YAML::NodeType::Map);
  if (!impl->node.IsMap()) return InvalidArgument(source_name + ": the top level must be a mapping of keys");
  return ConfigReader(impl);
}

StatusOr<ConfigReader> ConfigReader::FromFile(const std::string& path) {
  std::ifstream in(path);
  if (!in) return NotFound("cannot open config file '" + path + "'");
  std::stringstream ss;
  ss << in.rdbuf();
  return FromString(ss.str(), path);
}

std::string ConfigReader::Where(const std::string& key) const {
  return impl_->source + ": '" + impl_->prefix + key + "'";
}

bool ConfigReader::Has(const std::string& key) const { return impl_->node.IsMap() && impl_->node[key].IsDefined(); }

namespace {

template <typename T>
bool Convert(const YAML::Node& n, T* out) {
  if (!n.IsScalar()) return false;
  try {
    *out = n.as<T>();
    return true;
  } catch (const YAML::Exception&) {
    return false;
  }
}

}  // namespace

Status ConfigReader::Get(const std::string& key, double* value, double min, double max) {
  if (!Has(key)) return Status::Ok();
  impl_->used.insert(key);
  double v;
  if (!Convert(impl_->node[key], &v) || !std::isfinite(v)) return InvalidArgument(Where(key) + " must be a number");
  if (v < min || v > max) {
    std::ostringstream ss;
    ss << Where(key) << " = " << v << " is out of range [" << min << ", " << max << "]";
    return OutOfRange(ss.str());
  }
  *value = v;
  return Status::Ok();
}

Status ConfigReader::Get(const std::string& key, float* value, double min, double max) {
  double v = *value;
  TANDEM_RETURN_IF_ERROR(Get(key, &v, min, max));
  *value = static_cast<float>(v);
  return Status::Ok();
}

Status ConfigReader::Get(const std::string& key, int* value, int min, int max) {
  if (!Has(key)) return Status::Ok();
  impl_->used.insert(key);
  double d;
  if (!Convert(impl_->node[key], &d) || d != std::floor(d)) return InvalidArgument(Where(key) + " must be an integer");
  if (d < min || d > max) {
    return OutOfRange(Where(key) + " = " + impl_->node[key].as<std::string>() + " is out of range [" +
                      std::to_string(min) + ", " + std::to_string(max) + "]");
  }
  *value = static_cast<int>(d);
  return Status::Ok();
}

Status ConfigReader::Get(const std::string& key, bool* value) {
  if (!Has(key)) return Status::Ok();
  impl_->used.insert(key);
  bool v;
  if (!Convert(impl_->node[key], &v)) return InvalidArgument(Where(key) + " must be true or false");
  *value = v;
  return Status::Ok();
}

Status ConfigReader::Get(const std::string& key, std::string* value) {
  if (!Has(key)) return Status::Ok();
  impl_->used.insert(key);
  std::string v;
  if (!Convert(impl_->node[key], &v)) return InvalidArgument(Where(key) + " must be a string");
  *value = v;
  return Status::Ok();
}

Status ConfigReader::GetChoice(const std::string& key, std::string* value, const std::vector<std::string>& allowed) {
  std::string v = *value;
  TANDEM_RETURN_IF_ERROR(Get(key, &v));
  if (!Has(key)) return Status::Ok();
  for (const std::string& a : allowed) {
    if (a == v) {
      *value = v;
      return Status::Ok();
    }
  }
  std::string list;
  for (const std::string& a : allowed) list += (list.empty() ? "" : ", ") + a;
  return InvalidArgument(Where(key) + " = '" + v + "' is not one of: " + list);
}

Status ConfigReader::Get(const std::string& key, std::vector<double>* value, int expected_size) {
  if (!Has(key)) return Status::Ok();
  impl_->used.insert(key);
  const YAML::Node n = impl_->node[key];
  if (!n.IsSequence()) return InvalidArgument(Where(key) + " must be a list of numbers");
  std::vector<double> v;
  for (const YAML::Node& e : n) {
    double d;
    if (!Convert(e, &d) || !std::isfinite(d)) return InvalidArgument(Where(key) + " must be a list of numbers");
    v.push_back(d);
  }
  if (expected_size >= 0 && static_cast<int>(v.size()) != expected_size) {
    return InvalidArgument(Where(key) + " must have " + std::to_string(expected_size) + " numbers, has " +
                           std::to_string(v.size()));
  }
  *value = v;
  return Status::Ok();
}

ConfigReader ConfigReader::Section(const std::string& key) {
  auto child = std::make_shared<Impl>();
  child->source = impl_->source;
  child->prefix = impl_->prefix + key + ".";
  if (Has(key)) {
    impl_->used.insert(key);
    const YAML::Node n = impl_->node[key];
    if (n.IsMap()) {
      child->node = n;
    } else if (!n.IsNull()) {
      child->not_a_map = impl_->prefix + key;
    }
  }
  if (!child->node.IsDefined() || child->node.IsNull()) child->node = YAML::Node(YAML::NodeType::Map);
  impl_->children.push_back(child);
  return ConfigReader(child);
}

Status ConfigReader::Finish() const {
  if (!impl_->not_a_map.empty()) {
    return InvalidArgument(impl_->source + ": '" + impl_->not_a_map + "' must be a mapping of keys");
  }
  for (auto it = impl_->node.begin(); it != impl_->node.end(); ++it) {
    const std::string k = it->first.as<std::string>();
    if (!impl_->used.count(k)) return InvalidArgument(impl_->source + ": unknown key '" + impl_->prefix + k + "'");
  }
  for (const auto& c : impl_->children) TANDEM_RETURN_IF_ERROR(ConfigReader(c).Finish());
  return Status::Ok();
}

}  // namespace tandem
