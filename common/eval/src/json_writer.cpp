#include "tandem/eval/json_writer.h"

#include <cassert>
#include <cmath>
#include <cstdio>

namespace tandem::eval {

std::string JsonWriter::Quote(const std::string& s) {
  std::string out = "\"";
  for (unsigned char c : s) {
    switch (c) {
      case '"': out += "\\\""; break;
      case '\\': out += "\\\\"; break;
      case '\n': out += "\\n"; break;
      case '\r': out += "\\r"; break;
      case '\t': out += "\\t"; break;
      case '\b': out += "\\b"; break;
      case '\f': out += "\\f"; break;
      default:
        if (c < 0x20) {
          char buf[8];
          std::snprintf(buf, sizeof(buf), "\\u%04x", c);
          out += buf;
        } else {
          out += char(c);
        }
    }
  }
  out += '"';
  return out;
}

void JsonWriter::Indent() {
  out_ += '\n';
  out_.append(2 * stack_.size(), ' ');
}

void JsonWriter::BeforeValue() {
  if (stack_.empty()) {
    assert(!wrote_root_ && "JsonWriter: a second root value");
    wrote_root_ = true;
    return;
  }
  Level& level = stack_.back();
  if (level.is_object) {
    assert(expecting_value_after_key_ && "JsonWriter: a value in an object needs a Key first");
    expecting_value_after_key_ = false;
    return;
  }
  if (level.count++ > 0) out_ += ',';
  Indent();
}

JsonWriter& JsonWriter::Key(const std::string& key) {
  assert(!stack_.empty() && stack_.back().is_object && !expecting_value_after_key_);
  Level& level = stack_.back();
  if (level.count++ > 0) out_ += ',';
  Indent();
  out_ += Quote(key);
  out_ += ": ";
  expecting_value_after_key_ = true;
  return *this;
}

JsonWriter& JsonWriter::BeginObject() {
  BeforeValue();
  out_ += '{';
  stack_.push_back({true, 0});
  return *this;
}

JsonWriter& JsonWriter::EndObject() {
  assert(!stack_.empty() && stack_.back().is_object && !expecting_value_after_key_);
  const bool had_members = stack_.back().count > 0;
  stack_.pop_back();
  if (had_members) Indent();
  out_ += '}';
  return *this;
}

JsonWriter& JsonWriter::BeginArray() {
  BeforeValue();
  out_ += '[';
  stack_.push_back({false, 0});
  return *this;
}

JsonWriter& JsonWriter::EndArray() {
  assert(!stack_.empty() && !stack_.back().is_object);
  const bool had_members = stack_.back().count > 0;
  stack_.pop_back();
  if (had_members) Indent();
  out_ += ']';
  return *this;
}

JsonWriter& JsonWriter::Value(double v) {
  if (!std::isfinite(v)) return Null();
  BeforeValue();
  char buf[40];
  std::snprintf(buf, sizeof(buf), "%.12g", v);
  out_ += buf;
  return *this;
}

JsonWriter& JsonWriter::Value(int64_t v) {
  BeforeValue();
  out_ += std::to_string(v);
  return *this;
}

JsonWriter& JsonWriter::Value(uint64_t v) {
  BeforeValue();
  out_ += std::to_string(v);
  return *this;
}

JsonWriter& JsonWriter::Value(bool v) {
  BeforeValue();
  out_ += v ? "true" : "false";
  return *this;
}

JsonWriter& JsonWriter::Value(const std::string& v) {
  BeforeValue();
  out_ += Quote(v);
  return *this;
}

JsonWriter& JsonWriter::Null() {
  BeforeValue();
  out_ += "null";
  return *this;
}

std::string JsonWriter::str() const { return complete() ? out_ + "\n" : out_; }

}  // namespace tandem::eval
