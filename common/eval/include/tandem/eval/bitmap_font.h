// A 5x7 bitmap font for labelling plots without a font library. Covers
// digits, ASCII letters and common punctuation (. , - + : = ( ) [ ] / _ % ' ^);
// other characters draw as '?'.
#pragma once

#include <string>

#include "tandem/common/image.h"

namespace tandem::eval {

/// Glyph cell: 5x7 pixels plus one column of spacing, times `scale`.
constexpr int kGlyphWidth = 5;
constexpr int kGlyphHeight = 7;
constexpr int kGlyphAdvance = 6;

/// Width and height in pixels of `text` drawn at `scale`.
int TextWidth(const std::string& text, int scale = 1);
inline int TextHeight(int scale = 1) { return kGlyphHeight * scale; }

/// Draws `text` with its top-left corner at (x, y); pixels outside the image
/// are skipped.
void DrawText(ImageRgb* image, int x, int y, const std::string& text, Rgb8 color, int scale = 1);

/// True if the font has a glyph for `c` (else it draws '?').
bool HasGlyph(char c);

}  // namespace tandem::eval
