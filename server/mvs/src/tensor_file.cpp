#include "tandem/mvs/internal/tensor_file.h"

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <iterator>
#include <limits>
#include <sstream>
#include <vector>

namespace tandem::mvs::internal {
namespace {

constexpr uint64_t kMaxHeaderBytes = 64ull << 20;
constexpr int kMaxRank = 8;

struct DtypeInfo {
  const char* name;
  torch::ScalarType type;
  size_t bytes;
};
constexpr DtypeInfo kDtypes[] = {{"F32", torch::kFloat32, 4},
                                 {"F16", torch::kFloat16, 2},
                                 {"BF16", torch::kBFloat16, 2},
                                 {"I64", torch::kInt64, 8}};

const DtypeInfo* FindDtype(const std::string& name) {
  for (const DtypeInfo& d : kDtypes)
    if (name == d.name) return &d;
  return nullptr;
}
const DtypeInfo* FindDtype(torch::ScalarType type) {
  for (const DtypeInfo& d : kDtypes)
    if (type == d.type) return &d;
  return nullptr;
}

bool HostIsLittleEndian() {
  const uint16_t one = 1;
  uint8_t first = 0;
  std::memcpy(&first, &one, 1);
  return first == 1;
}

// Copies `count` elements of `size` bytes, reversing each element's bytes on
// a big-endian host (the file is little-endian).
void CopyLittleEndian(uint8_t* dst, const uint8_t* src, size_t count, size_t size) {
  if (HostIsLittleEndian()) {
    std::memcpy(dst, src, count * size);
    return;
  }
  for (size_t i = 0; i < count; ++i)
    for (size_t b = 0; b < size; ++b) dst[i * size + b] = src[i * size + size - 1 - b];
}

// ---- JSON (the subset a header uses, parsed strictly) -----------------------

struct Json {
  enum Kind { kNull, kBool, kNumber, kString, kArray, kObject } kind = kNull;
  bool boolean = false;
  bool integral = false;
  int64_t integer = 0;
  std::string text;
  std::vector<Json> items;
  std::vector<std::pair<std::string, Json>> members;
};

class JsonParser {
 public:
  explicit JsonParser(const std::string& text) : s_(text) {}

  Status Parse(Json* out) {
    TANDEM_RETURN_IF_ERROR(Value(out, 0));
    SkipSpace();
    if (pos_ != s_.size()) return Error("unexpected text after the header object");
    return Status::Ok();
  }

 private:
  Status Error(const std::string& what) const {
    return DataLoss("header byte " + std::to_string(pos_) + ": " + what);
  }
  void SkipSpace() {
    while (pos_ < s_.size() && (s_[pos_] == ' ' || s_[pos_] == '\t' || s_[pos_] == '\n' || s_[pos_] == '\r')) ++pos_;
  }
  bool Consume(char c) {
    SkipSpace();
    if (pos_ < s_.size() && s_[pos_] == c) {
      ++pos_;
      return true;
    }
    return false;
  }
  Status Value(Json* out, int depth) {
    if (depth > 16) return Error("nesting too deep");
    SkipSpace();
    if (pos_ >= s_.size()) return Error("unexpected end of the header");
    const char c = s_[pos_];
    if (c == '{') return Object(out, depth);
    if (c == '[') return Array(out, depth);
    if (c == '"') {
      out->kind = Json::kString;
      return String(&out->text);
    }
    if (c == '-' || (c >= '0' && c <= '9')) return Number(out);
    for (const char* word : {"true", "false", "null"}) {
      const size_t n = std::strlen(word);
      if (s_.compare(pos_, n, word) == 0) {
        pos_ += n;
        out->kind = word[0] == 'n' ? Json::kNull : Json::kBool;
        out->boolean = word[0] == 't';
        return Status::Ok();
      }
    }
    return Error(std::string("unexpected character '") + c + "'");
  }
  Status Object(Json* out, int depth) {
    out->kind = Json::kObject;
    ++pos_;
    if (Consume('}')) return Status::Ok();
    while (true) {
      SkipSpace();
      if (pos_ >= s_.size() || s_[pos_] != '"') return Error("expected a quoted key");
      std::string key;
      TANDEM_RETURN_IF_ERROR(String(&key));
      for (const auto& [k, v] : out->members)
        if (k == key) return Error("duplicate key \"" + key + "\"");
      if (!Consume(':')) return Error("expected ':' after key \"" + key + "\"");
      Json value;
      TANDEM_RETURN_IF_ERROR(Value(&value, depth + 1));
      out->members.emplace_back(std::move(key), std::move(value));
      if (Consume('}')) return Status::Ok();
      if (!Consume(',')) return Error("expected ',' or '}' in an object");
    }
  }
  Status Array(Json* out, int depth) {
    out->kind = Json::kArray;
    ++pos_;
    if (Consume(']')) return Status::Ok();
    while (true) {
      Json value;
      TANDEM_RETURN_IF_ERROR(Value(&value, depth + 1));
      out->items.push_back(std::move(value));
      if (Consume(']')) return Status::Ok();
      if (!Consume(',')) return Error("expected ',' or ']' in an array");
    }
  }
  Status String(std::string* out) {
    ++pos_;  // opening quote
    while (pos_ < s_.size()) {
      const char c = s_[pos_++];
      if (c == '"') return Status::Ok();
      if (static_cast<unsigned char>(c) < 0x20) return Error("control character in a string");
      if (c != '\\') {
        out->push_back(c);
        continue;
      }
      if (pos_ >= s_.size()) break;
      const char e = s_[pos_++];
      switch (e) {
        case '"': out->push_back('"'); break;
        case '\\': out->push_back('\\'); break;
        case '/': out->push_back('/'); break;
        case 'b': out->push_back('\b'); break;
        case 'f': out->push_back('\f'); break;
        case 'n': out->push_back('\n'); break;
        case 'r': out->push_back('\r'); break;
        case 't': out->push_back('\t'); break;
        case 'u': {
          if (pos_ + 4 > s_.size()) return Error("short \\u escape");
          unsigned code = 0;
          for (int i = 0; i < 4; ++i) {
            const char h = s_[pos_++];
            code <<= 4;
            if (h >= '0' && h <= '9') code |= unsigned(h - '0');
            else if (h >= 'a' && h <= 'f') code |= unsigned(h - 'a' + 10);
            else if (h >= 'A' && h <= 'F') code |= unsigned(h - 'A' + 10);
            else return Error("bad \\u escape");
          }
          // UTF-8 of the basic multilingual plane (names here are ASCII).
          if (code < 0x80) {
            out->push_back(char(code));
          } else if (code < 0x800) {
            out->push_back(char(0xC0 | (code >> 6)));
            out->push_back(char(0x80 | (code & 0x3F)));
          } else {
            out->push_back(char(0xE0 | (code >> 12)));
            out->push_back(char(0x80 | ((code >> 6) & 0x3F)));
            out->push_back(char(0x80 | (code & 0x3F)));
          }
          break;
        }
        default: return Error(std::string("bad escape '\\") + e + "'");
      }
    }
    return Error("unterminated string");
  }
  Status Number(Json* out) {
    out->kind = Json::kNumber;
    const size_t start = pos_;
    if (s_[pos_] == '-') ++pos_;
    bool digits = false, fraction = false;
    while (pos_ < s_.size()) {
      const char c = s_[pos_];
      if (c >= '0' && c <= '9') {
        digits = true;
      } else if (c == '.' || c == 'e' || c == 'E' || c == '+' || c == '-') {
        fraction = true;
      } else {
        break;
      }
      ++pos_;
    }
    if (!digits) return Error("malformed number");
    const std::string token = s_.substr(start, pos_ - start);
    out->integral = !fraction;
    if (out->integral) {
      errno = 0;
      char* end = nullptr;
      const long long v = std::strtoll(token.c_str(), &end, 10);
      if (errno != 0 || *end != '\0') return Error("integer " + token + " out of range");
      out->integer = v;
    }
    return Status::Ok();
  }

  const std::string& s_;
  size_t pos_ = 0;
};

std::string JsonQuote(const std::string& s) {
  std::string out = "\"";
  for (char c : s) {
    if (c == '"' || c == '\\') {
      out += '\\';
      out += c;
    } else if (static_cast<unsigned char>(c) < 0x20) {
      char buf[8];
      std::snprintf(buf, sizeof(buf), "\\u%04x", unsigned(static_cast<unsigned char>(c)));
      out += buf;
    } else {
      out += c;
    }
  }
  return out + "\"";
}

const Json* Member(const Json& object, const std::string& key) {
  for (const auto& [k, v] : object.members)
    if (k == key) return &v;
  return nullptr;
}

std::string ShapeText(const std::vector<int64_t>& shape) {
  std::string s;
  for (size_t i = 0; i < shape.size(); ++i) s += (i ? "x" : "") + std::to_string(shape[i]);
  return shape.empty() ? "scalar" : s;
}

struct Entry {
  std::string name;
  const DtypeInfo* dtype = nullptr;
  std::vector<int64_t> shape;
  uint64_t begin = 0, end = 0;
};

Status ParseEntry(const std::string& name, const Json& value, uint64_t data_bytes, Entry* entry) {
  const std::string what = "tensor '" + name + "'";
  if (value.kind != Json::kObject) return DataLoss(what + ": its header entry is not an object");
  const Json* dtype = Member(value, "dtype");
  const Json* shape = Member(value, "shape");
  const Json* offsets = Member(value, "data_offsets");
  if (!dtype || dtype->kind != Json::kString) return DataLoss(what + ": no \"dtype\" string");
  if (!shape || shape->kind != Json::kArray) return DataLoss(what + ": no \"shape\" array");
  if (!offsets || offsets->kind != Json::kArray || offsets->items.size() != 2) {
    return DataLoss(what + ": no \"data_offsets\" [begin, end]");
  }
  entry->name = name;
  entry->dtype = FindDtype(dtype->text);
  if (!entry->dtype) return DataLoss(what + ": unsupported dtype '" + dtype->text + "' (F32, F16, BF16, I64)");
  if (shape->items.size() > size_t(kMaxRank)) return DataLoss(what + ": rank " + std::to_string(shape->items.size()) + " > 8");
  uint64_t count = 1;
  for (const Json& d : shape->items) {
    if (d.kind != Json::kNumber || !d.integral || d.integer < 0) {
      return DataLoss(what + ": shape entries must be non-negative integers");
    }
    if (d.integer > 0 && count > std::numeric_limits<uint64_t>::max() / uint64_t(d.integer) / 8) {
      return DataLoss(what + ": shape too large");
    }
    count *= uint64_t(d.integer);
    entry->shape.push_back(d.integer);
  }
  for (const Json& o : offsets->items) {
    if (o.kind != Json::kNumber || !o.integral || o.integer < 0) {
      return DataLoss(what + ": data_offsets must be non-negative integers");
    }
  }
  entry->begin = uint64_t(offsets->items[0].integer);
  entry->end = uint64_t(offsets->items[1].integer);
  if (entry->end < entry->begin) {
    return DataLoss(what + ": data_offsets [" + std::to_string(entry->begin) + ", " + std::to_string(entry->end) +
                    "] end before they begin");
  }
  const uint64_t needed = count * entry->dtype->bytes;
  if (entry->end - entry->begin != needed) {
    return DataLoss(what + ": data_offsets [" + std::to_string(entry->begin) + ", " + std::to_string(entry->end) +
                    "] span " + std::to_string(entry->end - entry->begin) + " bytes but " + entry->dtype->name +
                    " of shape " + ShapeText(entry->shape) + " needs " + std::to_string(needed));
  }
  if (entry->end > data_bytes) {
    return DataLoss(what + " ends at data byte " + std::to_string(entry->end) + " but the file holds only " +
                    std::to_string(data_bytes) + " data bytes (truncated?)");
  }
  return Status::Ok();
}

}  // namespace

Status WriteTensorFile(const std::string& path, const TensorFile& file) {
  std::vector<std::pair<std::string, torch::Tensor>> tensors;
  std::ostringstream header;
  header << "{";
  uint64_t offset = 0;
  bool first = true;
  for (const auto& [name, tensor] : file.tensors) {
    if (name == "__metadata__") return InvalidArgument("a tensor may not be named __metadata__");
    const DtypeInfo* dtype = FindDtype(tensor.scalar_type());
    if (!dtype) return InvalidArgument("tensor '" + name + "' has a dtype the file format does not store");
    if (tensor.dim() > kMaxRank) return InvalidArgument("tensor '" + name + "' has rank > 8");
    torch::Tensor t = tensor.detach().to(torch::kCPU).contiguous();
    const uint64_t bytes = uint64_t(t.numel()) * dtype->bytes;
    header << (first ? "" : ",") << JsonQuote(name) << ":{\"dtype\":\"" << dtype->name << "\",\"shape\":[";
    for (int64_t d = 0; d < t.dim(); ++d) header << (d ? "," : "") << t.size(d);
    header << "],\"data_offsets\":[" << offset << "," << offset + bytes << "]}";
    offset += bytes;
    first = false;
    tensors.emplace_back(name, std::move(t));
  }
  header << (first ? "" : ",") << "\"__metadata__\":{";
  bool first_meta = true;
  for (const auto& [key, value] : file.metadata) {
    header << (first_meta ? "" : ",") << JsonQuote(key) << ":" << JsonQuote(value);
    first_meta = false;
  }
  header << "}}";
  std::string text = header.str();
  text.append((8 - text.size() % 8) % 8, ' ');

  const std::string temporary = path + ".partial";
  {
    std::ofstream out(temporary, std::ios::binary | std::ios::trunc);
    if (!out) return NotFound(temporary + ": cannot open for writing");
    uint8_t length[8];
    uint64_t n = text.size();
    for (int i = 0; i < 8; ++i) length[i] = uint8_t(n >> (8 * i));
    out.write(reinterpret_cast<const char*>(length), 8);
    out.write(text.data(), std::streamsize(text.size()));
    std::vector<uint8_t> buffer;
    for (const auto& [name, t] : tensors) {
      const size_t size = FindDtype(t.scalar_type())->bytes;
      buffer.resize(size_t(t.numel()) * size);
      CopyLittleEndian(buffer.data(), static_cast<const uint8_t*>(t.data_ptr()), size_t(t.numel()), size);
      out.write(reinterpret_cast<const char*>(buffer.data()), std::streamsize(buffer.size()));
    }
    out.close();
    if (!out) {
      std::remove(temporary.c_str());
      return Internal(temporary + ": writing failed (disk full?)");
    }
  }
  if (std::rename(temporary.c_str(), path.c_str()) != 0) {
    std::remove(temporary.c_str());
    return Internal("cannot rename " + temporary + " to " + path);
  }
  return Status::Ok();
}

StatusOr<TensorFile> ReadTensorFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return NotFound(path + ": cannot open");
  std::vector<uint8_t> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  auto fail = [&path](const std::string& what) { return DataLoss(path + ": " + what); };
  if (bytes.size() < 8) {
    return fail("truncated: " + std::to_string(bytes.size()) + " bytes, shorter than the 8-byte header length");
  }
  uint64_t header_bytes = 0;
  for (int i = 7; i >= 0; --i) header_bytes = (header_bytes << 8) | bytes[size_t(i)];
  if (header_bytes < 2 || header_bytes > kMaxHeaderBytes || header_bytes > bytes.size() - 8) {
    return fail("header length " + std::to_string(header_bytes) + " does not fit the file of " +
                std::to_string(bytes.size()) + " bytes (not a tensor file, or truncated)");
  }
  const std::string text(bytes.begin() + 8, bytes.begin() + 8 + std::ptrdiff_t(header_bytes));
  Json root;
  if (Status s = JsonParser(text).Parse(&root); !s.ok()) return fail(s.message());
  if (root.kind != Json::kObject) return fail("the header is not a JSON object");

  const uint64_t data_bytes = bytes.size() - 8 - header_bytes;
  const uint8_t* data = bytes.data() + 8 + header_bytes;
  TensorFile file;
  std::vector<Entry> entries;
  for (const auto& [name, value] : root.members) {
    if (name == "__metadata__") {
      if (value.kind != Json::kObject) return fail("__metadata__ is not an object");
      for (const auto& [key, v] : value.members) {
        if (v.kind != Json::kString) return fail("__metadata__ \"" + key + "\" is not a string");
        file.metadata[key] = v.text;
      }
      continue;
    }
    Entry e;
    if (Status s = ParseEntry(name, value, data_bytes, &e); !s.ok()) return fail(s.message());
    entries.push_back(std::move(e));
  }
  // The spans must tile the data: sorted by begin, each starts where the last ended.
  std::vector<const Entry*> sorted;
  for (const Entry& e : entries) sorted.push_back(&e);
  std::sort(sorted.begin(), sorted.end(), [](const Entry* a, const Entry* b) {
    return a->begin != b->begin ? a->begin < b->begin : a->end < b->end;
  });
  uint64_t expected = 0;
  for (const Entry* e : sorted) {
    if (e->begin < expected) {
      return fail("tensor '" + e->name + "' overlaps the tensor before it (data_offsets begin " +
                  std::to_string(e->begin) + " < " + std::to_string(expected) + ")");
    }
    if (e->begin > expected) {
      return fail("a gap of " + std::to_string(e->begin - expected) + " bytes precedes tensor '" + e->name + "'");
    }
    expected = e->end;
  }
  if (expected != data_bytes) {
    return fail(std::to_string(data_bytes - expected) + " bytes after the last tensor's data (a damaged file?)");
  }
  for (const Entry& e : entries) {
    torch::Tensor t = torch::empty(e.shape, torch::TensorOptions().dtype(e.dtype->type));
    CopyLittleEndian(static_cast<uint8_t*>(t.data_ptr()), data + e.begin, size_t(t.numel()), e.dtype->bytes);
    file.tensors[e.name] = std::move(t);
  }
  return file;
}

}  // namespace tandem::mvs::internal
