// The map-work scheduler: latest-wins replacement, per-lane ordering and
// exclusion, round-robin fairness, bounded queues, cancellation on removal.
#include <atomic>
#include <chrono>
#include <future>
#include <mutex>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "tandem/service/scheduler.h"

namespace tandem::service {
namespace {

TEST(SchedulerTest, LatestWinsReplacesTheWaitingJob) {
  SchedulerOptions o;
  o.num_workers = 1;
  Scheduler s(o);
  const auto lane = s.AddLane();
  std::promise<void> release;
  std::shared_future<void> gate = release.get_future().share();
  std::atomic<bool> started{false};
  ASSERT_TRUE(s.PostOrdered(lane, {[&] { started = true; gate.wait(); }, {}}).ok());
  while (!started) std::this_thread::yield();
  std::vector<int> ran, cancelled;
  std::mutex m;
  for (int i = 0; i < 5; ++i) {
    ASSERT_TRUE(s.PostLatest(lane, {[&, i] { std::lock_guard<std::mutex> l(m); ran.push_back(i); },
                                    [&, i] { std::lock_guard<std::mutex> l(m); cancelled.push_back(i); }})
                    .ok());
  }
  release.set_value();
  s.WaitIdle(lane);
  EXPECT_EQ(ran, std::vector<int>({4}));
  EXPECT_EQ(cancelled, std::vector<int>({0, 1, 2, 3}));
  EXPECT_EQ(s.stats().latest_replaced, 4u);
}

TEST(SchedulerTest, ALaneRunsOneJobAtATimeInOrder) {
  SchedulerOptions o;
  o.num_workers = 4;
  o.max_ordered_per_lane = 1000;
  Scheduler s(o);
  const auto lane = s.AddLane();
  std::atomic<int> running{0}, max_running{0};
  std::vector<int> order;
  for (int i = 0; i < 200; ++i) {
    ASSERT_TRUE(s.PostOrdered(lane, {[&, i] {
                                       const int r = ++running;
                                       max_running = std::max(max_running.load(), r);
                                       order.push_back(i);
                                       --running;
                                     },
                                     {}})
                    .ok());
  }
  s.WaitIdle(lane);
  EXPECT_EQ(max_running.load(), 1);
  ASSERT_EQ(order.size(), 200u);
  for (int i = 0; i < 200; ++i) EXPECT_EQ(order[size_t(i)], i);
}

TEST(SchedulerTest, LanesTakeTurns) {
  SchedulerOptions o;
  o.num_workers = 1;
  o.max_ordered_per_lane = 100;
  Scheduler s(o);
  const auto a = s.AddLane(), b = s.AddLane();
  std::promise<void> release;
  std::shared_future<void> gate = release.get_future().share();
  const auto blocker = s.AddLane();
  ASSERT_TRUE(s.PostOrdered(blocker, {[gate] { gate.wait(); }, {}}).ok());
  std::vector<char> order;
  for (int i = 0; i < 10; ++i) ASSERT_TRUE(s.PostOrdered(a, {[&] { order.push_back('a'); }, {}}).ok());
  for (int i = 0; i < 3; ++i) ASSERT_TRUE(s.PostOrdered(b, {[&] { order.push_back('b'); }, {}}).ok());
  release.set_value();
  s.WaitIdle(a);
  s.WaitIdle(b);
  // b's three jobs interleave with a's instead of waiting for all ten.
  EXPECT_EQ(std::string(order.begin(), order.begin() + 6), "ababab");
}

TEST(SchedulerTest, QueuesAreBoundedAndRemovalCancels) {
  SchedulerOptions o;
  o.num_workers = 1;
  o.max_ordered_per_lane = 2;
  Scheduler s(o);
  const auto lane = s.AddLane();
  std::promise<void> release;
  std::shared_future<void> gate = release.get_future().share();
  std::atomic<bool> started{false};
  ASSERT_TRUE(s.PostOrdered(lane, {[&] { started = true; gate.wait(); }, {}}).ok());
  while (!started) std::this_thread::yield();
  std::atomic<int> cancelled{0}, ran{0};
  ASSERT_TRUE(s.PostOrdered(lane, {[&] { ++ran; }, [&] { ++cancelled; }}).ok());
  ASSERT_TRUE(s.PostOrdered(lane, {[&] { ++ran; }, [&] { ++cancelled; }}).ok());
  EXPECT_EQ(s.PostOrdered(lane, {[&] { ++ran; }, [&] { ++cancelled; }}).code(), StatusCode::kResourceExhausted);
  ASSERT_TRUE(s.PostLatest(lane, {[&] { ++ran; }, [&] { ++cancelled; }}).ok());
  s.RemoveLane(lane);  // from outside while a job runs: does not wait
  EXPECT_EQ(cancelled.load(), 3);
  EXPECT_EQ(s.PostOrdered(lane, {[&] { ++ran; }, {}}).code(), StatusCode::kNotFound);
  release.set_value();
  s.WaitIdle(lane);
  EXPECT_EQ(ran.load(), 0);
}

TEST(SchedulerTest, PostIfIdleWaitsForNothingAndYieldsToQueuedWork) {
  SchedulerOptions o;
  o.num_workers = 1;
  Scheduler s(o);
  const auto lane = s.AddLane();
  std::atomic<int> ran{0};
  ASSERT_TRUE(s.PostIfIdle(lane, {[&] { ++ran; }, {}}).ok());
  s.WaitIdle(lane);
  EXPECT_EQ(ran.load(), 1);
  std::promise<void> release;
  std::shared_future<void> gate = release.get_future().share();
  std::atomic<bool> started{false};
  ASSERT_TRUE(s.PostOrdered(lane, {[&] { started = true; gate.wait(); }, {}}).ok());
  while (!started) std::this_thread::yield();
  EXPECT_EQ(s.PostIfIdle(lane, {[&] { ++ran; }, {}}).code(), StatusCode::kFailedPrecondition) << "running";
  release.set_value();
  s.WaitIdle(lane);
  ASSERT_TRUE(s.PostLatest(lane, {[&] { ++ran; }, {}}).ok());
  s.WaitIdle(lane);
  EXPECT_EQ(ran.load(), 2);
  s.RemoveLane(lane);
  EXPECT_EQ(s.PostIfIdle(lane, {[&] { ++ran; }, {}}).code(), StatusCode::kNotFound);
}

}  // namespace
}  // namespace tandem::service
