#include "tandem/eval/bitmap_font.h"

#include <gtest/gtest.h>

namespace tandem::eval {
namespace {

size_t CountColor(const ImageRgb& img, Rgb8 c) {
  size_t n = 0;
  for (const Rgb8& p : img.pixels()) n += p.r == c.r && p.g == c.g && p.b == c.b;
  return n;
}

TEST(BitmapFont, CoversPlotCharacters) {
  const std::string needed =
      "0123456789.-+:=()[]/_%' ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz";
  for (char c : needed) EXPECT_TRUE(HasGlyph(c)) << "'" << c << "'";
  EXPECT_FALSE(HasGlyph('~'));
}

TEST(BitmapFont, DrawsGlyphPixelsAtScale) {
  const Rgb8 ink{10, 20, 30};
  ImageRgb img(40, 30, Rgb8{255, 255, 255});
  DrawText(&img, 2, 3, "1", ink, 1);
  EXPECT_EQ(CountColor(img, ink), 10u);  // the '1' glyph has 10 lit pixels
  EXPECT_EQ(img(4, 3).r, ink.r);         // its top pixel, column 2 of row 0
  ImageRgb big(40, 30, Rgb8{255, 255, 255});
  DrawText(&big, 0, 0, "1", ink, 2);
  EXPECT_EQ(CountColor(big, ink), 40u);
  // Unknown characters draw as '?', and drawing past the border is clipped.
  ImageRgb q(40, 30, Rgb8{255, 255, 255}), q2(40, 30, Rgb8{255, 255, 255});
  DrawText(&q, 0, 0, "~", ink, 1);
  DrawText(&q2, 0, 0, "?", ink, 1);
  EXPECT_EQ(q.pixels().size(), q2.pixels().size());
  EXPECT_EQ(CountColor(q, ink), CountColor(q2, ink));
  DrawText(&q, 38, 28, "888", ink, 3);
}

TEST(BitmapFont, TextWidth) {
  EXPECT_EQ(TextWidth("", 1), 0);
  EXPECT_EQ(TextWidth("a", 1), 5);
  EXPECT_EQ(TextWidth("ab", 1), 11);
  EXPECT_EQ(TextWidth("ab", 2), 22);
  EXPECT_EQ(TextHeight(2), 14);
}

}  // namespace
}  // namespace tandem::eval
