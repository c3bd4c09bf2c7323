// How the client side (MappingClient, GrpcMeshFollower, the tandem_client and
// tandem_viewer commands) secures its channel to a tandem_server.
//
// With no CA file the channel is insecure (plain-text gRPC, as for loopback);
// with one it is TLS (grpc::SslCredentials): the server's certificate must be
// signed by that CA and name the host of the server address (or
// server_name). A client certificate and key are needed only by a server
// configured with tls.client_ca_file (mutual TLS).
#pragma once

#include <string>

#include "tandem/common/status.h"

namespace tandem::net {

struct ChannelSecurity {
  std::string ca_file;      ///< PEM CA(s) that signed the server's certificate; empty = insecure
  std::string cert_file;    ///< optional PEM client certificate chain (with key_file)
  std::string key_file;     ///< its PEM private key
  std::string server_name;  ///< optional: the name to verify in the server's certificate instead of the host
  bool tls() const { return !ca_file.empty(); }
  Status Validate() const;
  /// "TLS (CA ca.pem)" or "insecure (no TLS)", for the commands' log lines.
  std::string Describe() const;
};

}  // namespace tandem::net
