// A small streaming JSON writer (RFC 8259 output, two-space indentation), so
// evaluation results can be written without a JSON library.
//
//   JsonWriter w;
//   w.BeginObject();
//   w.Key("ate").BeginObject().Key("rmse_m").Value(0.0135).EndObject();
//   w.EndObject();
//   WriteFile(path, w.str());
//
// Non-finite numbers are written as null. Misuse (a value without a key in
// an object, unbalanced End*) is a programmer error and asserts.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace tandem::eval {

class JsonWriter {
 public:
  JsonWriter& BeginObject();
  JsonWriter& EndObject();
  JsonWriter& BeginArray();
  JsonWriter& EndArray();
  JsonWriter& Key(const std::string& key);

  JsonWriter& Value(double v);
  JsonWriter& Value(int v) { return Value(int64_t(v)); }
  JsonWriter& Value(int64_t v);
  JsonWriter& Value(uint64_t v);
  JsonWriter& Value(bool v);
  JsonWriter& Value(const std::string& v);
  JsonWriter& Value(const char* v) { return Value(std::string(v)); }
  JsonWriter& Null();

  /// Key(key).Value(v).
  template <typename T>
  JsonWriter& Field(const std::string& key, const T& v) {
    return Key(key).Value(v);
  }

  /// The document so far (complete once every Begin* has its End*), ending
  /// in a newline when complete.
  std::string str() const;
  bool complete() const { return stack_.empty() && wrote_root_; }

  /// `s` as a JSON string literal with quotes and escapes.
  static std::string Quote(const std::string& s);

 private:
  struct Level {
    bool is_object;
    int count;
  };
  void BeforeValue();
  void Indent();

  std::string out_;
  std::vector<Level> stack_;
  bool expecting_value_after_key_ = false;
  bool wrote_root_ = false;
};

}  // namespace tandem::eval
