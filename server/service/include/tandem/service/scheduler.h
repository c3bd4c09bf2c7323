// One scheduler for the map work of all sessions.
//
// Each session owns a lane. A lane holds
//  - an ordered queue (bounded) of small jobs that must run in order:
//    ingesting messages, saving, downloading the mesh;
//  - one latest-wins slot for map work (depth + fusion + ray-cast + meshing +
//    Draco): posting a newer window replaces the one waiting there, whose
//    `cancel` is called (the session reports its keyframe as skipped).
// Jobs of a lane never run concurrently (so a session's map needs no lock
// against itself); ordered jobs go before the latest-wins slot. Worker
// threads take lanes round-robin, so a busy session cannot starve the others.
// Sessions are placed on GPUs by the server (placement.h); the workers are
// shared by all devices (each GPU's MVS engine serialises its own use).
#pragma once

#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <mutex>
#include <optional>
#include <thread>
#include <vector>

#include "tandem/common/status.h"

namespace tandem::service {

struct SchedulerOptions {
  int num_workers = 2;              ///< worker threads, >= 1
  size_t max_ordered_per_lane = 32; ///< ordered jobs waiting per lane
  Status Validate() const;
};

/// A unit of work. `cancel` (may be empty) is called instead of `run` when the
/// job is dropped: replaced in the latest-wins slot, its lane removed, or the
/// scheduler stopped. Exactly one of the two is called, on some thread, never
/// under the scheduler's lock.
struct Job {
  std::function<void()> run;
  std::function<void()> cancel;
};

class Scheduler {
 public:
  using LaneId = uint64_t;

  explicit Scheduler(const SchedulerOptions& options);
  ~Scheduler();  ///< Stop()
  Scheduler(const Scheduler&) = delete;
  Scheduler& operator=(const Scheduler&) = delete;

  LaneId AddLane();
  /// Cancels the lane's waiting jobs and forgets it once its running job (if
  /// any) ends. Does not wait, so a job may remove its own lane.
  void RemoveLane(LaneId lane);
  /// Queues an ordered job; ResourceExhausted when the lane's queue is full,
  /// NotFound when the lane is gone (the job is then not called at all).
  Status PostOrdered(LaneId lane, Job job);
  /// Queues an ordered job only when the lane has nothing queued or running
  /// (background work that yields to the session's own): FailedPrecondition when
  /// busy, NotFound when the lane is gone (the job is then not called).
  Status PostIfIdle(LaneId lane, Job job);
  /// Puts a job in the latest-wins slot, cancelling the one waiting there.
  Status PostLatest(LaneId lane, Job job);
  /// Blocks until the lane has nothing queued or running (not from a worker).
  void WaitIdle(LaneId lane);
  /// Finishes running jobs, cancels the rest, joins the workers. Idempotent.
  void Stop();

  struct Stats {
    uint64_t jobs_run = 0, jobs_cancelled = 0, latest_replaced = 0;
  };
  Stats stats() const;

 private:
  struct Lane {
    std::deque<Job> ordered;
    std::optional<Job> latest;
    bool running = false;
    bool removed = false;
  };
  void WorkerLoop();
  // Next runnable lane after the round-robin cursor, or end().
  std::map<LaneId, Lane>::iterator NextLane();

  SchedulerOptions options_;
  mutable std::mutex mutex_;
  std::condition_variable work_cv_, idle_cv_;
  std::map<LaneId, Lane> lanes_;
  LaneId next_lane_ = 1;
  LaneId cursor_ = 0;  // the lane that ran last
  bool stopping_ = false;
  Stats stats_;
  std::vector<std::thread> workers_;
};

}  // namespace tandem::service
