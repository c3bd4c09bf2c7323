#include "tandem/dds/mesh_dds.h"

#include <algorithm>
#include <chrono>
#include <condition_variable>
#include <cstring>
#include <map>
#include <mutex>
#include <set>
#include <thread>
#include <tuple>

#include <dds/dds.h>

#include "mesh_block.h"

namespace tandem::dds {
namespace {

std::string DdsError(const char* what, dds_return_t rc) {
  return std::string(what) + ": " + dds_strretcode(rc);
}

// Domains created with an explicit configuration are shared by the
// publishers and subscribers of this process and deleted with the last one.
class DomainRegistry {
 public:
  static DomainRegistry& Get() {
    static DomainRegistry r;
    return r;
  }
  Status Acquire(const DdsOptions& o) {
    const std::string xml = CycloneConfigXml(o);
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = domains_.find(o.domain_id);
    if (it != domains_.end()) {
      if (it->second.xml != xml) {
        return FailedPrecondition("DDS domain " + std::to_string(o.domain_id) +
                                  " is already in use in this process with another network_interface");
      }
      ++it->second.refs;
      return Status::Ok();
    }
    Entry e;
    e.xml = xml;
    if (!xml.empty()) {
      e.domain = dds_create_domain(dds_domainid_t(o.domain_id), xml.c_str());
      if (e.domain < 0) return Internal(DdsError("dds_create_domain", e.domain));
    }
    e.refs = 1;
    domains_[o.domain_id] = e;
    return Status::Ok();
  }
  void Release(int domain_id) {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = domains_.find(domain_id);
    if (it == domains_.end() || --it->second.refs > 0) return;
    if (it->second.domain > 0) dds_delete(it->second.domain);
    domains_.erase(it);
  }

 private:
  struct Entry {
    std::string xml;
    dds_entity_t domain = 0;
    int refs = 0;
  };
  std::mutex mutex_;
  std::map<int, Entry> domains_;
};

// A participant and the mesh topic; deletes both (recursively) on destruction.
struct Endpoint {
  int domain_id = -1;
  dds_entity_t participant = 0;
  dds_entity_t topic = 0;

  Status Open(const DdsOptions& o) {
    TANDEM_RETURN_IF_ERROR(o.Validate());
    TANDEM_RETURN_IF_ERROR(DomainRegistry::Get().Acquire(o));
    domain_id = o.domain_id;
    participant = dds_create_participant(dds_domainid_t(o.domain_id), nullptr, nullptr);
    if (participant < 0) return Internal(DdsError("dds_create_participant", participant));
    topic = dds_create_topic(participant, &tandem_idl_MeshBlock_desc, o.topic.c_str(), nullptr, nullptr);
    if (topic < 0) return Internal(DdsError(("dds_create_topic \"" + o.topic + "\"").c_str(), topic));
    return Status::Ok();
  }
  ~Endpoint() {
    if (participant > 0) dds_delete(participant);
    if (domain_id >= 0) DomainRegistry::Get().Release(domain_id);
  }
};

// The QoS of both sides (see the header).
dds_qos_t* MeshQos() {
  dds_qos_t* q = dds_create_qos();
  dds_qset_reliability(q, DDS_RELIABILITY_RELIABLE, DDS_SECS(1));
  dds_qset_durability(q, DDS_DURABILITY_TRANSIENT_LOCAL);
  dds_qset_history(q, DDS_HISTORY_KEEP_LAST, 1);
  return q;
}

using Key = std::tuple<std::string, int, int, int>;

void SetKey(tandem_idl_MeshBlock* s, const std::string& session_id, int x, int y, int z) {
  std::memset(s->session_id, 0, sizeof s->session_id);
  std::memcpy(s->session_id, session_id.data(), std::min(session_id.size(), sizeof s->session_id - 1));
  s->x = x;
  s->y = y;
  s->z = z;
}

}  // namespace

Status DdsOptions::Validate() const {
  if (domain_id < 0 || domain_id > 230) return InvalidArgument("dds.domain_id must be in [0, 230]");
  if (topic.empty() || topic.size() > 255) return InvalidArgument("dds.topic must have 1..255 characters");
  for (char c : topic) {
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '/' || c == '-' || c == '.')) {
      return InvalidArgument("dds.topic \"" + topic + "\": only letters, digits and _ / - . are allowed");
    }
  }
  for (char c : network_interface) {
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '.' || c == ':' || c == '-' || c == '_')) {
      return InvalidArgument("dds.network_interface \"" + network_interface + "\" is not an address or interface name");
    }
  }
  return Status::Ok();
}

std::string CycloneConfigXml(const DdsOptions& o) {
  if (o.network_interface.empty()) return "";
  const bool loopback = o.network_interface.rfind("127.", 0) == 0 || o.network_interface == "lo";
  const std::string attr = std::isdigit(static_cast<unsigned char>(o.network_interface[0])) ? "address" : "name";
  std::string xml = "<CycloneDDS><Domain id=\"any\"><General><Interfaces><NetworkInterface " + attr + "=\"" +
                    o.network_interface + "\"/></Interfaces>";
  if (loopback) {
    // The loopback interface has no multicast: discover the participants of
    // this host by unicast (participant indices 0..MaxAutoParticipantIndex).
    xml += "<AllowMulticast>false</AllowMulticast></General><Discovery><ParticipantIndex>auto</ParticipantIndex>"
           "<MaxAutoParticipantIndex>40</MaxAutoParticipantIndex><Peers><Peer address=\"127.0.0.1\"/></Peers>"
           "</Discovery>";
  } else {
    xml += "</General>";
  }
  xml += "</Domain></CycloneDDS>";
  return xml;
}

// ============================================================ publisher ===

struct MeshPublisher::Impl {
  Endpoint endpoint;
  dds_entity_t writer = 0;
  mutable std::mutex mutex;
  std::map<std::string, std::set<std::tuple<int, int, int>>> live;  // per session
  Stats stats;
};

MeshPublisher::MeshPublisher(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
MeshPublisher::~MeshPublisher() = default;

StatusOr<std::unique_ptr<MeshPublisher>> MeshPublisher::Create(const DdsOptions& options) {
  auto impl = std::make_unique<Impl>();
  TANDEM_RETURN_IF_ERROR(impl->endpoint.Open(options));
  dds_qos_t* q = MeshQos();
  // Deleting the writer (server exit) must not delete the blocks from the
  // viewers: unregister only.
  dds_qset_writer_data_lifecycle(q, false);
  impl->writer = dds_create_writer(impl->endpoint.participant, impl->endpoint.topic, q, nullptr);
  dds_delete_qos(q);
  if (impl->writer < 0) return Internal(DdsError("dds_create_writer", impl->writer));
  return std::unique_ptr<MeshPublisher>(new MeshPublisher(std::move(impl)));
}

Status MeshPublisher::Publish(const std::string& session_id, double lattice_step, uint64_t generation,
                              const std::vector<Block>& blocks) {
  if (session_id.empty() || session_id.size() > kMaxSessionIdLength) {
    return InvalidArgument("session id must have 1.." + std::to_string(kMaxSessionIdLength) + " characters");
  }
  std::lock_guard<std::mutex> lock(impl_->mutex);
  auto& live = impl_->live[session_id];
  tandem_idl_MeshBlock s{};
  Status result;
  for (const Block& b : blocks) {
    SetKey(&s, session_id, b.x, b.y, b.z);
    s.version = b.version;
    s.generation = generation;
    s.lattice_step = lattice_step;
    dds_return_t rc;
    if (!b.draco || b.draco->empty()) {
      s.draco = {};
      if (!live.erase({b.x, b.y, b.z})) continue;  // no reader ever had it
      rc = dds_dispose(impl_->writer, &s);
      if (rc >= 0) ++impl_->stats.disposed;
    } else {
      s.draco._length = s.draco._maximum = uint32_t(b.draco->size());
      s.draco._buffer = reinterpret_cast<uint8_t*>(const_cast<char*>(b.draco->data()));
      s.draco._release = false;
      rc = dds_write(impl_->writer, &s);
      if (rc >= 0) {
        live.insert({b.x, b.y, b.z});
        ++impl_->stats.written;
        impl_->stats.bytes += b.draco->size();
      }
    }
    if (rc < 0 && result.ok()) result = Internal(DdsError("dds_write/dispose", rc));
  }
  if (live.empty()) impl_->live.erase(session_id);
  return result;
}

Status MeshPublisher::ForgetSession(const std::string& session_id) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  auto it = impl_->live.find(session_id);
  if (it == impl_->live.end()) return Status::Ok();
  tandem_idl_MeshBlock s{};
  Status result;
  for (const auto& [x, y, z] : it->second) {
    SetKey(&s, session_id, x, y, z);
    dds_return_t rc = dds_unregister_instance(impl_->writer, &s);
    if (rc < 0 && result.ok()) result = Internal(DdsError("dds_unregister_instance", rc));
  }
  impl_->live.erase(it);
  return result;
}

MeshPublisher::Stats MeshPublisher::stats() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  Stats s = impl_->stats;
  s.live_instances = 0;
  for (const auto& [id, keys] : impl_->live) s.live_instances += keys.size();
  return s;
}

int MeshPublisher::matched_readers() const {
  dds_publication_matched_status_t st{};
  if (dds_get_publication_matched_status(impl_->writer, &st) < 0) return 0;
  return int(st.current_count);
}

// =========================================================== subscriber ===

struct MeshSubscriber::Impl {
  Endpoint endpoint;
  dds_entity_t reader = 0, waitset = 0, guard = 0, readcond = 0;
  std::string filter;
  Callback callback;
  std::thread thread;
  bool stop = false;  // under mutex
  mutable std::mutex mutex;
  mutable std::condition_variable changed;
  std::map<Key, MeshBlockSample> blocks;
  Stats stats;

  void Loop();
  void TakeAll();
};

void MeshSubscriber::Impl::TakeAll() {
  constexpr int kBatch = 64;
  for (;;) {
    void* samples[kBatch] = {nullptr};
    dds_sample_info_t infos[kBatch];
    const dds_return_t n = dds_take(reader, samples, infos, kBatch, kBatch);
    if (n <= 0) return;
    std::vector<MeshBlockSample> changes;
    for (int i = 0; i < n; ++i) {
      const auto* s = static_cast<const tandem_idl_MeshBlock*>(samples[i]);
      MeshBlockSample b;
      b.session_id.assign(s->session_id, strnlen(s->session_id, sizeof s->session_id));
      if (!filter.empty() && b.session_id != filter) continue;
      b.x = s->x;
      b.y = s->y;
      b.z = s->z;
      const bool alive = infos[i].valid_data && s->draco._length > 0;
      if (infos[i].valid_data) {
        b.version = s->version;
        b.generation = s->generation;
        b.lattice_step = s->lattice_step;
        b.draco = std::make_shared<const std::string>(reinterpret_cast<const char*>(s->draco._buffer),
                                                      s->draco._length);
      } else {
        b.draco = std::make_shared<const std::string>();
      }
      // An invalid sample without a dispose is a writer going away
      // (NOT_ALIVE_NO_WRITERS): keep the block.
      if (!alive && infos[i].instance_state != DDS_IST_NOT_ALIVE_DISPOSED && !infos[i].valid_data) continue;
      changes.push_back(std::move(b));
    }
    dds_return_loan(reader, samples, n);
    {
      std::lock_guard<std::mutex> lock(mutex);
      for (const MeshBlockSample& b : changes) {
        const Key key{b.session_id, b.x, b.y, b.z};
        if (b.draco->empty()) {
          ++stats.disposed;
          blocks.erase(key);
        } else {
          ++stats.samples;
          stats.bytes += b.draco->size();
          blocks[key] = b;
        }
      }
    }
    changed.notify_all();
    if (callback) {
      for (const MeshBlockSample& b : changes) callback(b);
    }
    if (n < kBatch) return;
  }
}

void MeshSubscriber::Impl::Loop() {
  for (;;) {
    {
      std::lock_guard<std::mutex> lock(mutex);
      if (stop) return;
    }
    dds_attach_t triggered[2];
    dds_waitset_wait(waitset, triggered, 2, DDS_MSECS(500));
    TakeAll();
  }
}

MeshSubscriber::MeshSubscriber(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

MeshSubscriber::~MeshSubscriber() {
  {
    std::lock_guard<std::mutex> lock(impl_->mutex);
    impl_->stop = true;
  }
  dds_set_guardcondition(impl_->guard, true);
  if (impl_->thread.joinable()) impl_->thread.join();
}

StatusOr<std::unique_ptr<MeshSubscriber>> MeshSubscriber::Create(const DdsOptions& options,
                                                                 std::string session_filter, Callback callback) {
  auto impl = std::make_unique<Impl>();
  impl->filter = std::move(session_filter);
  impl->callback = std::move(callback);
  TANDEM_RETURN_IF_ERROR(impl->endpoint.Open(options));
  const dds_entity_t p = impl->endpoint.participant;
  dds_qos_t* q = MeshQos();
  impl->reader = dds_create_reader(p, impl->endpoint.topic, q, nullptr);
  dds_delete_qos(q);
  if (impl->reader < 0) return Internal(DdsError("dds_create_reader", impl->reader));
  impl->waitset = dds_create_waitset(p);
  impl->readcond = dds_create_readcondition(impl->reader, DDS_ANY_STATE);
  impl->guard = dds_create_guardcondition(p);
  if (impl->waitset < 0 || impl->readcond < 0 || impl->guard < 0) return Internal("cannot create the DDS waitset");
  if (dds_waitset_attach(impl->waitset, impl->readcond, impl->readcond) < 0 ||
      dds_waitset_attach(impl->waitset, impl->guard, impl->guard) < 0) {
    return Internal("cannot attach to the DDS waitset");
  }
  Impl* raw = impl.get();
  impl->thread = std::thread([raw] { raw->Loop(); });
  return std::unique_ptr<MeshSubscriber>(new MeshSubscriber(std::move(impl)));
}

std::vector<MeshBlockSample> MeshSubscriber::Blocks() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  std::vector<MeshBlockSample> out;
  out.reserve(impl_->blocks.size());
  for (const auto& [k, b] : impl_->blocks) out.push_back(b);
  return out;
}

size_t MeshSubscriber::num_blocks() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return impl_->blocks.size();
}

bool MeshSubscriber::WaitFor(const std::function<bool(size_t)>& pred, double timeout_s) const {
  std::unique_lock<std::mutex> lock(impl_->mutex);
  return impl_->changed.wait_for(lock, std::chrono::duration<double>(timeout_s),
                                 [&] { return pred(impl_->blocks.size()); });
}

MeshSubscriber::Stats MeshSubscriber::stats() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return impl_->stats;
}

int MeshSubscriber::matched_writers() const {
  dds_subscription_matched_status_t st{};
  if (dds_get_subscription_matched_status(impl_->reader, &st) < 0) return 0;
  return int(st.current_count);
}

}  // namespace tandem::dds
