#include "tandem/service/scheduler.h"

namespace tandem::service {

Status SchedulerOptions::Validate() const {
  if (num_workers < 1 || num_workers > 256) return InvalidArgument("scheduler.num_workers must be in [1, 256]");
  if (max_ordered_per_lane < 1) return InvalidArgument("scheduler.max_ordered_per_lane must be >= 1");
  return Status::Ok();
}

Scheduler::Scheduler(const SchedulerOptions& options) : options_(options) {
  const int n = options_.num_workers < 1 ? 1 : options_.num_workers;
  for (int i = 0; i < n; ++i) workers_.emplace_back([this] { WorkerLoop(); });
}

Scheduler::~Scheduler() { Stop(); }

Scheduler::LaneId Scheduler::AddLane() {
  std::lock_guard<std::mutex> lock(mutex_);
  const LaneId id = next_lane_++;
  lanes_[id];
  return id;
}

void Scheduler::RemoveLane(LaneId lane) {
  std::vector<Job> dropped;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = lanes_.find(lane);
    if (it == lanes_.end()) return;
    for (Job& j : it->second.ordered) dropped.push_back(std::move(j));
    if (it->second.latest) dropped.push_back(std::move(*it->second.latest));
    stats_.jobs_cancelled += dropped.size();
    if (it->second.running) {
      it->second.ordered.clear();
      it->second.latest.reset();
      it->second.removed = true;
    } else {
      lanes_.erase(it);
    }
    idle_cv_.notify_all();
  }
  for (Job& j : dropped) {
    if (j.cancel) j.cancel();
  }
}

Status Scheduler::PostOrdered(LaneId lane, Job job) {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = lanes_.find(lane);
    if (stopping_ || it == lanes_.end() || it->second.removed) return NotFound("the session's work lane is closed");
    if (it->second.ordered.size() >= options_.max_ordered_per_lane) {
      return ResourceExhausted("the session's work queue is full (" + std::to_string(options_.max_ordered_per_lane) +
                               " jobs)");
    }
    it->second.ordered.push_back(std::move(job));
  }
  work_cv_.notify_one();
  return Status::Ok();
}

Status Scheduler::PostIfIdle(LaneId lane, Job job) {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = lanes_.find(lane);
    if (stopping_ || it == lanes_.end() || it->second.removed) return NotFound("the session's work lane is closed");
    const Lane& l = it->second;
    if (l.running || !l.ordered.empty() || l.latest) return FailedPrecondition("the session's lane is busy");
    it->second.ordered.push_back(std::move(job));
  }
  work_cv_.notify_one();
  return Status::Ok();
}

Status Scheduler::PostLatest(LaneId lane, Job job) {
  std::optional<Job> replaced;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = lanes_.find(lane);
    if (stopping_ || it == lanes_.end() || it->second.removed) return NotFound("the session's work lane is closed");
    replaced = std::move(it->second.latest);
    it->second.latest = std::move(job);
    if (replaced) {
      ++stats_.latest_replaced;
      ++stats_.jobs_cancelled;
    }
  }
  work_cv_.notify_one();
  if (replaced && replaced->cancel) replaced->cancel();
  return Status::Ok();
}

void Scheduler::WaitIdle(LaneId lane) {
  std::unique_lock<std::mutex> lock(mutex_);
  idle_cv_.wait(lock, [&] {
    auto it = lanes_.find(lane);
    return it == lanes_.end() || (!it->second.running && it->second.ordered.empty() && !it->second.latest);
  });
}

std::map<Scheduler::LaneId, Scheduler::Lane>::iterator Scheduler::NextLane() {
  auto runnable = [](const Lane& l) { return !l.running && !l.removed && (!l.ordered.empty() || l.latest); };
  // Round-robin: lanes after the cursor first, then from the start.
  for (auto it = lanes_.upper_bound(cursor_); it != lanes_.end(); ++it) {
    if (runnable(it->second)) return it;
  }
  for (auto it = lanes_.begin(); it != lanes_.end() && it->first <= cursor_; ++it) {
    if (runnable(it->second)) return it;
  }
  return lanes_.end();
}

void Scheduler::WorkerLoop() {
  std::unique_lock<std::mutex> lock(mutex_);
  while (true) {
    auto it = lanes_.end();
    work_cv_.wait(lock, [&] {
      if (stopping_) return true;
      it = NextLane();
      return it != lanes_.end();
    });
    if (stopping_) return;
    Lane& lane = it->second;
    const LaneId id = it->first;
    Job job;
    if (!lane.ordered.empty()) {
      job = std::move(lane.ordered.front());
      lane.ordered.pop_front();
    } else {
      job = std::move(*lane.latest);
      lane.latest.reset();
    }
    lane.running = true;
    cursor_ = id;
    lock.unlock();
    if (job.run) job.run();
    job = Job{};  // release captures outside the lock
    lock.lock();
    ++stats_.jobs_run;
    auto after = lanes_.find(id);
    if (after != lanes_.end()) {
      after->second.running = false;
      if (after->second.removed) lanes_.erase(after);
    }
    idle_cv_.notify_all();
    work_cv_.notify_one();  // this lane may have more work for another worker
  }
}

void Scheduler::Stop() {
  std::vector<Job> dropped;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (stopping_ && workers_.empty()) return;
    stopping_ = true;
    for (auto& [id, lane] : lanes_) {
      for (Job& j : lane.ordered) dropped.push_back(std::move(j));
      if (lane.latest) dropped.push_back(std::move(*lane.latest));
      lane.ordered.clear();
      lane.latest.reset();
    }
    stats_.jobs_cancelled += dropped.size();
  }
  work_cv_.notify_all();
  for (std::thread& t : workers_) t.join();
  workers_.clear();
  for (Job& j : dropped) {
    if (j.cancel) j.cancel();
  }
  std::lock_guard<std::mutex> lock(mutex_);
  idle_cv_.notify_all();
}

Scheduler::Stats Scheduler::stats() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return stats_;
}

}  // namespace tandem::service
