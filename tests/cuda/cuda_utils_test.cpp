#include "tandem/cuda/cuda_utils.h"

#include <vector>

#include <gtest/gtest.h>

namespace tandem::cuda {
namespace {

TEST(CudaUtilsTest, FillRunsOnTheGpu) {
  const auto devices = QueryDevices();
  if (devices.empty()) GTEST_SKIP() << "no CUDA device on this machine (CUDA code is compiled, not run)";
  EXPECT_FALSE(devices[0].name.empty());
  EXPECT_GT(devices[0].total_bytes, 0u);
  auto stream = Stream::Create();
  ASSERT_TRUE(stream.ok()) << stream.status().ToString();
  auto buf = DeviceBuffer<float>::Allocate(1000);
  ASSERT_TRUE(buf.ok()) << buf.status().ToString();
  ASSERT_TRUE(FillAsync(buf->get(), 1000, 2.5f, stream->get()).ok());
  std::vector<float> host(1000, 0.0f);
  ASSERT_TRUE(buf->CopyToHost(host.data(), 1000, stream->get()).ok());
  ASSERT_TRUE(stream->Synchronize().ok());
  for (float v : host) ASSERT_EQ(v, 2.5f);
}

TEST(CudaUtilsTest, ErrorsBecomeStatus) {
  const Status s = CheckCuda(cudaErrorMemoryAllocation, "cudaMalloc(huge)");
  EXPECT_FALSE(s.ok());
  EXPECT_NE(s.message().find("cudaMalloc(huge)"), std::string::npos);
  EXPECT_NE(s.message().find("cudaErrorMemoryAllocation"), std::string::npos);
}

}  // namespace
}  // namespace tandem::cuda
