// TLS between the real tandem_server process and real clients: a CA and a
// server certificate made with openssl at test time; MappingClient and the
// tandem_viewer command connect with the CA; without TLS or with another CA
// they fail with UNAVAILABLE and a message that says why; a server that
// requires client certificates refuses a client without one.
#include <sys/wait.h>
#include <unistd.h>

#include <filesystem>
#include <thread>

#include <gtest/gtest.h>

#include "service_test_utils.h"
#include "tandem/common/io.h"
#include "tandem/net/mapping_client.h"
#include "tandem/net/mesh_follower.h"
#include "test_utils.h"

namespace tandem::net {
namespace {

using service::testing::Sequence;

class TlsTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { seq_ = new Sequence(service::testing::MakeSequence(5, 3)); }
  static void TearDownTestSuite() { delete seq_; }
  void SetUp() override {
    dir_ = tandem::testing::MakeTempDir("tls_test");
    std::string why;
    pki_ = service::testing::MakeTestPki(dir_ + "/pki", &why);
    if (pki_.dir.empty()) GTEST_SKIP() << why;
  }
  void TearDown() override {
    if (server_.pid > 0) {
      EXPECT_TRUE(server_.Alive()) << server_.Log();
      EXPECT_EQ(server_.Terminate(), 0) << server_.Log();
    }
    (void)tandem::RemoveTree(dir_);
  }
  void StartServer(bool require_client_certificates) {
    std::string yaml = "tls:\n  cert_file: " + pki_.server_cert + "\n  key_file: " + pki_.server_key + "\n";
    if (require_client_certificates) yaml += "  client_ca_file: " + pki_.ca_cert + "\n";
    server_ = service::testing::LaunchServer(TANDEM_SERVER_EXE, dir_ + "/store", yaml);
    ASSERT_GT(server_.port, 0) << "tandem_server did not start: " << server_.Log();
  }
  std::string Address() const { return "127.0.0.1:" + std::to_string(server_.port); }
  std::unique_ptr<MappingClient> Client(const ChannelSecurity& security) {
    ClientOptions o;
    o.server_address = Address();
    o.security = security;
    o.rpc_timeout_s = 3;
    auto c = MappingClient::Create(o, seq_->camera);
    EXPECT_TRUE(c.ok()) << c.status().ToString();
    return c.ok() ? std::move(*c) : nullptr;
  }
  void Feed(MappingClient* c, size_t i) {
    KeyframeUpload kf;
    kf.id = i + 1;
    kf.image = std::make_shared<const ImageRgb>(seq_->frames[i].rgb);
    kf.sensor_depth = std::make_shared<const DepthMap>(seq_->frames[i].depth);
    kf.T_world_cam = seq_->poses[i];
    c->AddKeyframe(kf);
    std::vector<WindowMemberPose> window;
    for (size_t k = 0; k <= i; ++k) window.push_back({k + 1, seq_->poses[k], 0, 0});
    c->UpdateWindow(window);
  }
  // Runs tandem_viewer with `args`; its exit code, stdout + stderr in *out.
  int Viewer(const std::vector<std::string>& args, std::string* out) {
    const std::string log = dir_ + "/viewer.log";
    pid_t pid = fork();
    if (pid == 0) {
      FILE* f = std::freopen(log.c_str(), "w", stdout);
      (void)f;
      dup2(STDOUT_FILENO, STDERR_FILENO);
      std::vector<std::string> all = {TANDEM_VIEWER_EXE};
      all.insert(all.end(), args.begin(), args.end());
      std::vector<char*> argv;
      for (auto& a : all) argv.push_back(a.data());
      argv.push_back(nullptr);
      execv(argv[0], argv.data());
      _exit(127);
    }
    int status = 0;
    waitpid(pid, &status, 0);
    auto text = ReadFile(log);
    *out = text.ok() ? *text : "";
    return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  }

  static Sequence* seq_;
  std::string dir_;
  service::testing::TestPki pki_;
  service::testing::ServerProcess server_;
};
Sequence* TlsTest::seq_ = nullptr;

TEST_F(TlsTest, ClientsWithTheCaConnectOthersGetUnavailable) {
  StartServer(false);
  EXPECT_NE(server_.Log().find("TLS on"), std::string::npos) << server_.Log();

  // With the CA: a whole (short) session, then a viewer process gets the mesh.
  ChannelSecurity tls;
  tls.ca_file = pki_.ca_cert;
  auto client = Client(tls);
  ASSERT_TRUE(client);
  Status opened = client->Open();
  ASSERT_TRUE(opened.ok()) << opened.ToString() << "\n" << server_.Log();
  client->Start();
  for (size_t i = 0; i < seq_->frames.size(); ++i) Feed(client.get(), i);
  ASSERT_TRUE(client->Finish(60).ok()) << client->stats().last_error;
  EXPECT_EQ(client->stats().keyframes_acknowledged, seq_->frames.size());
  EXPECT_GE(client->stats().fused, 1u);
  const SessionCredentials creds = client->credentials();
  std::string out;
  EXPECT_EQ(Viewer({"--server", Address(), "--session", creds.session_id, "--token", creds.viewer_token, "--tls-ca",
                    pki_.ca_cert, "--out", dir_ + "/mesh.ply", "--exit-at-blocks", "1", "--timeout", "30", "--quiet"},
                   &out),
            0)
      << out;
  EXPECT_NE(out.find("TLS (CA"), std::string::npos) << out;
  EXPECT_TRUE(std::filesystem::exists(dir_ + "/mesh.ply")) << out;

  // Without TLS, and with a CA that did not sign the server's certificate.
  auto plain = Client({});
  ASSERT_TRUE(plain);
  Status refused = plain->Open();
  ASSERT_FALSE(refused.ok());
  EXPECT_NE(refused.message().find("UNAVAILABLE"), std::string::npos) << refused.message();
  EXPECT_NE(refused.message().find("--tls-ca"), std::string::npos) << refused.message();
  ChannelSecurity wrong;
  wrong.ca_file = pki_.other_ca_cert;
  auto other = Client(wrong);
  ASSERT_TRUE(other);
  refused = other->Open();
  ASSERT_FALSE(refused.ok());
  EXPECT_NE(refused.message().find("UNAVAILABLE"), std::string::npos) << refused.message();
  EXPECT_NE(refused.message().find("did this CA sign"), std::string::npos) << refused.message();
  // The viewer command says so too and exits 1.
  EXPECT_EQ(Viewer({"--server", Address(), "--session", creds.session_id, "--token", creds.viewer_token, "--out",
                    dir_ + "/none.ply", "--timeout", "10"},
                   &out),
            1)
      << out;
  EXPECT_NE(out.find("UNAVAILABLE"), std::string::npos) << out;
  EXPECT_NE(out.find("insecure"), std::string::npos) << out;
  // A missing CA file is an error that names it, before any connection.
  ChannelSecurity missing;
  missing.ca_file = dir_ + "/no-such-ca.pem";
  ClientOptions o;
  o.server_address = Address();
  o.security = missing;
  auto bad = MappingClient::Create(o, seq_->camera);
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("no-such-ca.pem"), std::string::npos) << bad.status().ToString();
}

TEST_F(TlsTest, MutualTlsNeedsAClientCertificate) {
  StartServer(true);
  EXPECT_NE(server_.Log().find("client certificates required"), std::string::npos) << server_.Log();
  ChannelSecurity tls;
  tls.ca_file = pki_.ca_cert;
  auto anonymous = Client(tls);
  ASSERT_TRUE(anonymous);
  Status refused = anonymous->Open();
  ASSERT_FALSE(refused.ok());
  EXPECT_NE(refused.message().find("UNAVAILABLE"), std::string::npos) << refused.message();
  tls.cert_file = pki_.client_cert;
  tls.key_file = pki_.client_key;
  auto client = Client(tls);
  ASSERT_TRUE(client);
  Status opened = client->Open();
  EXPECT_TRUE(opened.ok()) << opened.ToString() << "\n" << server_.Log();
}

TEST_F(TlsTest, ServerRefusesBadTlsConfiguration) {
  // A key without a certificate, and a certificate file that is not PEM:
  // the server exits 2 (config) or 1 (start) with a message naming the option.
  for (const std::string& yaml : {"tls:\n  key_file: " + pki_.server_key + "\n",
                                  "tls:\n  cert_file: " + pki_.server_key + "\n  key_file: " + pki_.server_key + "\n"}) {
    service::testing::ServerProcess p = service::testing::LaunchServer(TANDEM_SERVER_EXE, dir_ + "/store2", yaml);
    EXPECT_EQ(p.port, 0);
    int status = 0;
    waitpid(p.pid, &status, 0);
    EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) != 0);
    EXPECT_NE(p.Log().find("tls"), std::string::npos) << p.Log();
  }
}

}  // namespace
}  // namespace tandem::net
