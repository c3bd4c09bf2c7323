#include "channel.h"

#include "tandem/common/io.h"

namespace tandem::net {
namespace {

StatusOr<std::string> ReadPem(const std::string& path, const char* what, const char* needle) {
  auto text = ReadFile(path);
  if (!text.ok()) return InvalidArgument(std::string(what) + ": cannot read " + path + ": " + text.status().message());
  if (text->find("-----BEGIN ") == std::string::npos || text->find(needle) == std::string::npos) {
    return InvalidArgument(std::string(what) + ": " + path + " is not a PEM file holding " + needle);
  }
  return text;
}

const char* CodeName(grpc::StatusCode code) {
  switch (code) {
    case grpc::StatusCode::OK: return "OK";
    case grpc::StatusCode::CANCELLED: return "CANCELLED";
    case grpc::StatusCode::UNKNOWN: return "UNKNOWN";
    case grpc::StatusCode::INVALID_ARGUMENT: return "INVALID_ARGUMENT";
    case grpc::StatusCode::DEADLINE_EXCEEDED: return "DEADLINE_EXCEEDED";
    case grpc::StatusCode::NOT_FOUND: return "NOT_FOUND";
    case grpc::StatusCode::ALREADY_EXISTS: return "ALREADY_EXISTS";
    case grpc::StatusCode::PERMISSION_DENIED: return "PERMISSION_DENIED";
    case grpc::StatusCode::RESOURCE_EXHAUSTED: return "RESOURCE_EXHAUSTED";
    case grpc::StatusCode::FAILED_PRECONDITION: return "FAILED_PRECONDITION";
    case grpc::StatusCode::ABORTED: return "ABORTED";
    case grpc::StatusCode::OUT_OF_RANGE: return "OUT_OF_RANGE";
    case grpc::StatusCode::UNIMPLEMENTED: return "UNIMPLEMENTED";
    case grpc::StatusCode::INTERNAL: return "INTERNAL";
    case grpc::StatusCode::UNAVAILABLE: return "UNAVAILABLE";
    case grpc::StatusCode::DATA_LOSS: return "DATA_LOSS";
    case grpc::StatusCode::UNAUTHENTICATED: return "UNAUTHENTICATED";
    default: return "CODE";
  }
}

}  // namespace

Status ChannelSecurity::Validate() const {
  if (cert_file.empty() != key_file.empty()) return InvalidArgument("TLS: a client certificate needs its key (and back)");
  if (!cert_file.empty() && ca_file.empty()) {
    return InvalidArgument("TLS: a client certificate needs the CA of the server's certificate (--tls-ca)");
  }
  if (!server_name.empty() && ca_file.empty()) return InvalidArgument("TLS: a server name override needs --tls-ca");
  return Status::Ok();
}

std::string ChannelSecurity::Describe() const {
  if (!tls()) return "insecure (no TLS)";
  return "TLS (CA " + ca_file + (cert_file.empty() ? "" : ", client certificate " + cert_file) + ")";
}

StatusOr<std::shared_ptr<grpc::Channel>> MakeChannel(const std::string& address, const ChannelSecurity& security,
                                                     grpc::ChannelArguments args) {
  TANDEM_RETURN_IF_ERROR(security.Validate());
  if (!security.tls()) return grpc::CreateCustomChannel(address, grpc::InsecureChannelCredentials(), args);
  grpc::SslCredentialsOptions o;
  TANDEM_ASSIGN_OR_RETURN(o.pem_root_certs, ReadPem(security.ca_file, "TLS CA", "CERTIFICATE"));
  if (!security.cert_file.empty()) {
    TANDEM_ASSIGN_OR_RETURN(o.pem_cert_chain, ReadPem(security.cert_file, "TLS client certificate", "CERTIFICATE"));
    TANDEM_ASSIGN_OR_RETURN(o.pem_private_key, ReadPem(security.key_file, "TLS client key", "PRIVATE KEY"));
  }
  if (!security.server_name.empty()) args.SetSslTargetNameOverride(security.server_name);
  return grpc::CreateCustomChannel(address, grpc::SslCredentials(o), args);
}

std::string DescribeCallError(const std::string& what, const grpc::Status& status, const ChannelSecurity& security) {
  std::string text = what + ": " + CodeName(status.error_code()) + " (" + std::to_string(int(status.error_code())) +
                     ") " + status.error_message();
  if (status.error_code() == grpc::StatusCode::UNAVAILABLE) {
    text += security.tls()
                ? " [connecting with TLS (CA " + security.ca_file +
                      "): is the server up, does it use TLS, and did this CA sign its certificate for this host?]"
                : " [connecting without TLS: is the server up? If it uses TLS, pass its CA with --tls-ca]";
  }
  return text;
}

}  // namespace tandem::net
