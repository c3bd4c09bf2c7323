// The standard gRPC services of the tandem_server process: health checking
// (grpc.health.v1.Health/Check) and server reflection
// (grpc.reflection.v1alpha.ServerReflection), called as any gRPC tool would.
// Neither proto ships with Debian's gRPC, so the test speaks their (small,
// stable) wire format through a generic stub.
#include <chrono>
#include <map>
#include <set>
#include <string>
#include <vector>

#include <google/protobuf/descriptor.pb.h>
#include <google/protobuf/io/coded_stream.h>
#include <google/protobuf/wire_format_lite.h>
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include "service_test_utils.h"
#include "system_test_utils.h"
#include "test_utils.h"

namespace tandem::system_testing {
namespace {

using google::protobuf::internal::WireFormatLite;

// One length-delimited field.
std::string StringField(int number, const std::string& value) {
  std::string out;
  google::protobuf::io::StringOutputStream raw(&out);
  google::protobuf::io::CodedOutputStream coded(&raw);
  WireFormatLite::WriteString(number, value, &coded);
  coded.Trim();
  return out;
}

// The fields of a message: number -> values (varints as decimal text,
// length-delimited as bytes). Empty on a parse error (and `ok` false).
std::multimap<int, std::string> Fields(const std::string& bytes, bool* ok) {
  std::multimap<int, std::string> fields;
  google::protobuf::io::CodedInputStream in(reinterpret_cast<const uint8_t*>(bytes.data()), int(bytes.size()));
  *ok = true;
  while (uint32_t tag = in.ReadTag()) {
    const int number = WireFormatLite::GetTagFieldNumber(tag);
    switch (WireFormatLite::GetTagWireType(tag)) {
      case WireFormatLite::WIRETYPE_VARINT: {
        uint64_t v = 0;
        if (!in.ReadVarint64(&v)) *ok = false;
        fields.emplace(number, std::to_string(v));
        break;
      }
      case WireFormatLite::WIRETYPE_LENGTH_DELIMITED: {
        std::string s;
        if (!WireFormatLite::ReadBytes(&in, &s)) *ok = false;
        fields.emplace(number, s);
        break;
      }
      default:
        if (!WireFormatLite::SkipField(&in, tag)) *ok = false;
    }
    if (!*ok) return {};
  }
  return fields;
}

grpc::ByteBuffer ToBuffer(const std::string& s) {
  grpc::Slice slice(s);
  return grpc::ByteBuffer(&slice, 1);
}

std::string FromBuffer(const grpc::ByteBuffer& b) {
  std::vector<grpc::Slice> slices;
  (void)b.Dump(&slices);
  std::string s;
  for (const grpc::Slice& x : slices) s.append(reinterpret_cast<const char*>(x.begin()), x.size());
  return s;
}

// Waits for `tag` on `cq` (10 s at most); false when it did not come or failed.
bool Await(grpc::CompletionQueue* cq, void* tag) {
  void* got = nullptr;
  bool ok = false;
  const auto deadline = std::chrono::system_clock::now() + std::chrono::seconds(10);
  if (cq->AsyncNext(&got, &ok, deadline) != grpc::CompletionQueue::GOT_EVENT) return false;
  return got == tag && ok;
}

class ServerHealthTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = tandem::testing::MakeTempDir("server_health_test");
    server_ = service::testing::LaunchServer(TANDEM_SERVER_EXE, dir_ + "/store", "log_events: false\n",
                                             {"--depth-source", "sensor"});
    ASSERT_GT(server_.port, 0) << "tandem_server did not start: " << server_.Log();
    channel_ = grpc::CreateChannel("127.0.0.1:" + std::to_string(server_.port), grpc::InsecureChannelCredentials());
  }
  void TearDown() override {
    channel_.reset();
    if (server_.pid > 0) {
      EXPECT_EQ(server_.Terminate(), 0) << server_.Log();
    }
  }

  // grpc.health.v1.Health/Check: the status code and the serving status
  // (HealthCheckResponse.status: 1 SERVING, 2 NOT_SERVING).
  grpc::Status Check(const std::string& service, int* serving) {
    grpc::GenericStub stub(channel_);
    grpc::CompletionQueue cq;
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
    auto call = stub.PrepareUnaryCall(&ctx, "/grpc.health.v1.Health/Check", ToBuffer(StringField(1, service)), &cq);
    call->StartCall();
    grpc::ByteBuffer reply;
    grpc::Status status;
    int tag = 1;
    call->Finish(&reply, &status, &tag);
    EXPECT_TRUE(Await(&cq, &tag));
    *serving = 0;  // proto3: SERVING is sent, UNKNOWN (0) is not
    if (status.ok()) {
      bool ok = false;
      const auto fields = Fields(FromBuffer(reply), &ok);
      EXPECT_TRUE(ok);
      auto it = fields.find(1);
      if (it != fields.end()) *serving = std::stoi(it->second);
    }
    cq.Shutdown();
    void* t;
    bool o;
    while (cq.Next(&t, &o)) {
    }
    return status;
  }

  // One request on the ServerReflectionInfo stream; the response's fields.
  std::multimap<int, std::string> Reflect(const std::string& request) {
    grpc::GenericStub stub(channel_);
    grpc::CompletionQueue cq;
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
    int start = 1, write = 2, read = 3, done = 4, finish = 5;
    auto call = stub.PrepareCall(&ctx, "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo", &cq);
    call->StartCall(&start);
    EXPECT_TRUE(Await(&cq, &start));
    call->Write(ToBuffer(request), &write);
    EXPECT_TRUE(Await(&cq, &write));
    grpc::ByteBuffer reply;
    call->Read(&reply, &read);
    const bool got = Await(&cq, &read);
    EXPECT_TRUE(got);
    call->WritesDone(&done);
    EXPECT_TRUE(Await(&cq, &done));
    grpc::Status status;
    call->Finish(&status, &finish);
    EXPECT_TRUE(Await(&cq, &finish));
    EXPECT_TRUE(status.ok()) << status.error_message();
    cq.Shutdown();
    void* t;
    bool o;
    while (cq.Next(&t, &o)) {
    }
    bool ok = false;
    auto fields = got ? Fields(FromBuffer(reply), &ok) : std::multimap<int, std::string>{};
    EXPECT_TRUE(ok);
    return fields;
  }

  std::string dir_;
  service::testing::ServerProcess server_;
  std::shared_ptr<grpc::Channel> channel_;
};

TEST_F(ServerHealthTest, HealthCheckServesTheMappingServiceAndTheServer) {
  int serving = -1;
  grpc::Status st = Check("tandem.v1.Mapping", &serving);
  ASSERT_TRUE(st.ok()) << st.error_message();
  EXPECT_EQ(serving, 1);  // SERVING
  st = Check("", &serving);  // the server as a whole
  ASSERT_TRUE(st.ok()) << st.error_message();
  EXPECT_EQ(serving, 1);
  st = Check("tandem.v1.NoSuchService", &serving);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::NOT_FOUND) << st.error_message();
}

TEST_F(ServerHealthTest, ReflectionListsTheServicesAndDescribesMapping) {
  // ServerReflectionRequest.list_services (7) -> list_services_response (6):
  // repeated ServiceResponse (1) { name (1) }.
  const auto listed = Reflect(StringField(7, "*"));
  std::set<std::string> names;
  bool ok = false;
  for (auto [it, end] = listed.equal_range(6); it != end; ++it) {
    const auto services = Fields(it->second, &ok);
    ASSERT_TRUE(ok);
    for (auto [s, send] = services.equal_range(1); s != send; ++s) {
      const auto service = Fields(s->second, &ok);
      ASSERT_TRUE(ok);
      if (service.count(1)) names.insert(service.find(1)->second);
    }
  }
  EXPECT_TRUE(names.count("tandem.v1.Mapping")) << ::testing::PrintToString(names);
  EXPECT_TRUE(names.count("grpc.reflection.v1alpha.ServerReflection")) << ::testing::PrintToString(names);

  // file_containing_symbol (4) -> file_descriptor_response (4): repeated
  // bytes file_descriptor_proto (1); the Mapping service with its methods.
  const auto described = Reflect(StringField(4, "tandem.v1.Mapping"));
  ASSERT_EQ(described.count(4), 1u) << "no file_descriptor_response (error_response: "
                                    << described.count(7) << ")";
  const auto files = Fields(described.find(4)->second, &ok);
  ASSERT_TRUE(ok);
  std::set<std::string> methods;
  for (auto [f, end] = files.equal_range(1); f != end; ++f) {
    google::protobuf::FileDescriptorProto file;
    ASSERT_TRUE(file.ParseFromString(f->second));
    if (file.package() != "tandem.v1") continue;
    for (const auto& service : file.service()) {
      if (service.name() != "Mapping") continue;
      for (const auto& m : service.method()) methods.insert(m.name());
    }
  }
  for (const char* m : {"OpenSession", "Track", "SubscribeMesh", "DownloadMesh", "LoadSession"}) {
    EXPECT_TRUE(methods.count(m)) << m << " not in " << ::testing::PrintToString(methods);
  }
}

}  // namespace
}  // namespace tandem::system_testing
