#include "tandem/net/mesh_follower.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <thread>

#include <grpcpp/grpcpp.h>

#include "channel.h"
#include "tandem/mesh/mesh_codec.h"
#include "tandem/v1/mapping.grpc.pb.h"

namespace tandem::net {

// ============================================================ assembler ===

void MeshAssembler::Apply(int x, int y, int z, uint64_t version, std::shared_ptr<const std::string> draco) {
  std::lock_guard<std::mutex> lock(mutex_);
  const auto key = std::make_tuple(x, y, z);
  auto it = blocks_.find(key);
  if (it != blocks_.end()) {
    if (version != 0 && version < it->second.version) return;
    bytes_ -= it->second.draco->size();
    blocks_.erase(it);
  }
  if (!draco || draco->empty()) return;
  bytes_ += draco->size();
  blocks_[key] = Block{version, std::move(draco)};
}

size_t MeshAssembler::num_blocks() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return blocks_.size();
}

size_t MeshAssembler::total_bytes() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return bytes_;
}

StatusOr<TriangleMesh> MeshAssembler::BuildMesh(double lattice_step, size_t* bad) const {
  std::vector<std::shared_ptr<const std::string>> bytes;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    for (const auto& [k, b] : blocks_) bytes.push_back(b.draco);
  }
  mesh::MeshCodecOptions codec;
  codec.step = lattice_step;
  TANDEM_RETURN_IF_ERROR(codec.Validate());
  TriangleMesh joined;
  size_t failed = 0;
  for (const auto& b : bytes) {
    auto m = mesh::DecodeMesh(*b, codec);
    if (!m.ok()) {
      ++failed;
      continue;
    }
    joined.Append(*m);
  }
  if (bad) *bad = failed;
  return joined;
}

// ============================================================= follower ===

Status GrpcFollowerOptions::Validate() const {
  if (server_address.empty()) return InvalidArgument("server_address is required");
  if (session_id.empty()) return InvalidArgument("session_id is required");
  if (token.empty()) return InvalidArgument("token is required");
  TANDEM_RETURN_IF_ERROR(security.Validate());
  if (!(initial_backoff_s > 0) || !(max_backoff_s >= initial_backoff_s)) {
    return InvalidArgument("backoff: need 0 < initial_backoff_s <= max_backoff_s");
  }
  return Status::Ok();
}

struct GrpcMeshFollower::Impl {
  GrpcFollowerOptions opt;
  MeshAssembler* assembler = nullptr;
  std::unique_ptr<v1::Mapping::Stub> stub;
  double step = 0;
  UpdateCallback callback;

  mutable std::mutex mutex;
  mutable std::condition_variable cv;
  bool stopping = false, snapshot_done = false;
  uint64_t generation = 0, bytes = 0, reconnects = 0;
  std::string last_error;
  grpc::ClientContext* live = nullptr;
  std::thread thread;

  void Loop();
};

void GrpcMeshFollower::Impl::Loop() {
  double backoff = opt.initial_backoff_s;
  for (;;) {
    grpc::ClientContext ctx;
    ctx.AddMetadata("tandem-session-token", opt.token);
    v1::SubscribeMeshRequest req;
    req.set_session_id(opt.session_id);
    {
      std::lock_guard<std::mutex> lock(mutex);
      if (stopping) return;
      // Before the first snapshot is complete, start it over (a partial
      // snapshot is not a generation the viewer holds).
      req.set_since_generation(snapshot_done ? generation : 0);
      live = &ctx;
    }
    auto reader = stub->SubscribeMesh(&ctx, req);
    v1::MeshUpdate u;
    const auto t0 = std::chrono::steady_clock::now();
    while (reader->Read(&u)) {
      MeshUpdateInfo info;
      info.generation = u.generation();
      info.snapshot = u.snapshot();
      info.last_of_snapshot = u.last_of_snapshot();
      info.bytes = u.ByteSizeLong();
      for (const v1::MeshBlock& b : u.blocks()) {
        assembler->Apply(b.index().x(), b.index().y(), b.index().z(), b.version(),
                         std::make_shared<const std::string>(b.draco()));
        ++info.blocks;
        if (b.draco().empty()) ++info.deleted;
      }
      UpdateCallback cb;
      {
        std::lock_guard<std::mutex> lock(mutex);
        bytes += info.bytes;
        if (u.lattice_step() > 0 && std::isfinite(u.lattice_step())) step = u.lattice_step();
        if (!u.snapshot() || u.last_of_snapshot()) {
          generation = std::max(generation, u.generation());
          snapshot_done = true;
        }
        cb = callback;
      }
      cv.notify_all();
      if (cb) cb(info);
      u.Clear();
    }
    grpc::Status s = reader->Finish();
    std::unique_lock<std::mutex> lock(mutex);
    live = nullptr;
    if (stopping) return;
    last_error = s.ok() ? "the server ended the stream (session closed?)"
                        : DescribeCallError("SubscribeMesh", s, opt.security);
    if (s.error_code() == grpc::StatusCode::PERMISSION_DENIED || s.error_code() == grpc::StatusCode::UNAUTHENTICATED) {
      return;
    }
    ++reconnects;
    if (std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() > 5) {
      backoff = opt.initial_backoff_s;
    }
    cv.wait_for(lock, std::chrono::duration<double>(backoff), [&] { return stopping; });
    backoff = std::min(opt.max_backoff_s, backoff * 2);
  }
}

GrpcMeshFollower::GrpcMeshFollower(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
GrpcMeshFollower::~GrpcMeshFollower() { Stop(); }

StatusOr<std::unique_ptr<GrpcMeshFollower>> GrpcMeshFollower::Create(const GrpcFollowerOptions& options,
                                                                     MeshAssembler* assembler) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  auto impl = std::make_unique<Impl>();
  impl->opt = options;
  impl->assembler = assembler;
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(options.max_receive_message_bytes);
  args.SetInt(GRPC_ARG_INITIAL_RECONNECT_BACKOFF_MS, 100);
  args.SetInt(GRPC_ARG_MAX_RECONNECT_BACKOFF_MS, int(options.max_backoff_s * 1000));
  TANDEM_ASSIGN_OR_RETURN(std::shared_ptr<grpc::Channel> channel,
                          MakeChannel(options.server_address, options.security, args));
  impl->stub = v1::Mapping::NewStub(channel);
  grpc::ClientContext ctx;
  ctx.AddMetadata("tandem-session-token", options.token);
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
  v1::SessionRef ref;
  ref.set_session_id(options.session_id);
  v1::SessionInfo info;
  grpc::Status s = impl->stub->DescribeSession(&ctx, ref, &info);
  if (!s.ok()) {
    return FailedPrecondition(DescribeCallError("DescribeSession " + options.session_id, s, options.security));
  }
  // The server states its lattice; a server older than that field used
  // voxel / 256 (from its float voxel size).
  impl->step = info.mesh_lattice_step() > 0 ? info.mesh_lattice_step()
                                            : double(info.map().voxel_size()) / mesh::kDefaultStepsPerVoxel;
  if (!(impl->step > 0) || !std::isfinite(impl->step)) {
    return FailedPrecondition("DescribeSession " + options.session_id + ": the session states no usable mesh lattice step");
  }
  return std::unique_ptr<GrpcMeshFollower>(new GrpcMeshFollower(std::move(impl)));
}

void GrpcMeshFollower::SetUpdateCallback(UpdateCallback callback) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  impl_->callback = std::move(callback);
}

void GrpcMeshFollower::Start() {
  if (impl_->thread.joinable()) return;
  Impl* d = impl_.get();
  impl_->thread = std::thread([d] { d->Loop(); });
}

void GrpcMeshFollower::Stop() {
  {
    std::lock_guard<std::mutex> lock(impl_->mutex);
    impl_->stopping = true;
    if (impl_->live) impl_->live->TryCancel();
  }
  impl_->cv.notify_all();
  if (impl_->thread.joinable()) impl_->thread.join();
}

double GrpcMeshFollower::lattice_step() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return impl_->step;
}

uint64_t GrpcMeshFollower::generation() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return impl_->generation;
}

bool GrpcMeshFollower::snapshot_complete() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return impl_->snapshot_done;
}

bool GrpcMeshFollower::WaitForSnapshot(double timeout_s) const {
  std::unique_lock<std::mutex> lock(impl_->mutex);
  return impl_->cv.wait_for(lock, std::chrono::duration<double>(timeout_s), [&] { return impl_->snapshot_done; });
}

uint64_t GrpcMeshFollower::bytes_received() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return impl_->bytes;
}

uint64_t GrpcMeshFollower::reconnects() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return impl_->reconnects;
}

std::string GrpcMeshFollower::last_error() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return impl_->last_error;
}

}  // namespace tandem::net
