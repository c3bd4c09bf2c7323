#include "tandem/eval/json_writer.h"

#include <cmath>

#include <gtest/gtest.h>

namespace tandem::eval {
namespace {

TEST(JsonWriter, NestedDocument) {
  JsonWriter w;
  w.BeginObject();
  w.Field("name", "ate");
  w.Field("count", 3);
  w.Field("rmse_m", 0.25);
  w.Field("ok", true);
  w.Key("values").BeginArray().Value(1.5).Value(int64_t(-2)).EndArray();
  w.Key("empty").BeginObject().EndObject();
  w.Key("none").BeginArray().EndArray();
  w.EndObject();
  ASSERT_TRUE(w.complete());
  EXPECT_EQ(w.str(),
            "{\n"
            "  \"name\": \"ate\",\n"
            "  \"count\": 3,\n"
            "  \"rmse_m\": 0.25,\n"
            "  \"ok\": true,\n"
            "  \"values\": [\n"
            "    1.5,\n"
            "    -2\n"
            "  ],\n"
            "  \"empty\": {},\n"
            "  \"none\": []\n"
            "}\n");
}

TEST(JsonWriter, EscapesStringsAndWritesNonFiniteAsNull) {
  EXPECT_EQ(JsonWriter::Quote("a\"b\\c\n\t\x01"), "\"a\\\"b\\\\c\\n\\t\\u0001\"");
  JsonWriter w;
  w.BeginArray().Value(std::nan("")).Value(INFINITY).Value(1e-12).Value(uint64_t(18446744073709551615ull)).EndArray();
  EXPECT_EQ(w.str(), "[\n  null,\n  null,\n  1e-12,\n  18446744073709551615\n]\n");
}

TEST(JsonWriter, KeepsTwelveSignificantDigits) {
  JsonWriter w;
  w.Value(0.0134701234567891);
  EXPECT_EQ(w.str(), "0.0134701234568\n");
}

}  // namespace
}  // namespace tandem::eval
