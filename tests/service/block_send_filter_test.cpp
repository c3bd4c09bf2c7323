#include "tandem/service/block_send_filter.h"

#include <gtest/gtest.h>

namespace tandem::service {
namespace {

tsdf::BlockMesh Block(int x, float shift, uint8_t red = 100) {
  tsdf::BlockMesh b;
  b.index = {x, 0, 0};
  b.mesh.vertices = {{0.0f + shift, 0, 0}, {0.01f + shift, 0, 0}, {0, 0.01f, 0}, {0.01f, 0.01f, 0}};
  b.mesh.colors.assign(4, Rgb8{red, 50, 50});
  b.mesh.triangles = {{0, 1, 2}, {1, 3, 2}};
  return b;
}

TEST(BlockSendFilterTest, NewBlocksAreSentOnceEmptyOnesToo) {
  BlockSendFilter f(0.001);
  EXPECT_TRUE(f.ShouldSend(Block(0, 0), false));
  tsdf::BlockMesh empty;
  empty.index = {5, 0, 0};
  EXPECT_TRUE(f.ShouldSend(empty, false)) << "viewers hold every allocated block";
  f.Sent(empty);
  EXPECT_FALSE(f.ShouldSend(empty, false));
  EXPECT_FALSE(f.ShouldSend(empty, true));
}

TEST(BlockSendFilterTest, MovesWithinTheToleranceWaitForAnExactPass) {
  BlockSendFilter f(0.001);
  f.Sent(Block(0, 0));
  EXPECT_EQ(f.size(), 1u);
  EXPECT_FALSE(f.ShouldSend(Block(0, 0), false));
  EXPECT_FALSE(f.ShouldSend(Block(0, 0), true)) << "identical: nothing to send even exactly";
  EXPECT_FALSE(f.ShouldSend(Block(0, 0.0009f), false));
  EXPECT_TRUE(f.ShouldSend(Block(0, 0.0009f), true));
  EXPECT_TRUE(f.ShouldSend(Block(0, 0.0011f), false));
  // Against the copy sent, not the last seen: small steps add up.
  EXPECT_TRUE(f.ShouldSend(Block(0, 0.0006f), true));
  f.Sent(Block(0, 0.0006f));
  EXPECT_FALSE(f.ShouldSend(Block(0, 0.0015f), false));
  EXPECT_TRUE(f.ShouldSend(Block(0, 0.0017f), false));
}

TEST(BlockSendFilterTest, ColourTopologyAndDeletionAreSent) {
  BlockSendFilter f(0.001);
  f.Sent(Block(0, 0, 100));
  EXPECT_FALSE(f.ShouldSend(Block(0, 0, 100 + BlockSendFilter::kColorTolerance), false));
  EXPECT_TRUE(f.ShouldSend(Block(0, 0, 100 + BlockSendFilter::kColorTolerance + 1), false));
  tsdf::BlockMesh flipped = Block(0, 0);
  flipped.mesh.triangles[1] = {1, 2, 3};  // same counts, other triangles
  EXPECT_TRUE(f.ShouldSend(flipped, false));
  tsdf::BlockMesh fewer = Block(0, 0);
  fewer.mesh.triangles.pop_back();
  EXPECT_TRUE(f.ShouldSend(fewer, false));
  tsdf::BlockMesh gone;
  gone.index = {0, 0, 0};
  EXPECT_TRUE(f.ShouldSend(gone, false)) << "a sent block that lost its surface is deleted";
  f.Sent(gone);
  EXPECT_FALSE(f.ShouldSend(gone, true));
  EXPECT_TRUE(f.ShouldSend(Block(0, 0), false)) << "and sent again when it has one";
}

}  // namespace
}  // namespace tandem::service
