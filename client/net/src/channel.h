// Channel construction and connection-error hints shared by the client
// library's gRPC users (internal to tandem_client_net).
#pragma once

#include <memory>
#include <string>

#include <grpcpp/grpcpp.h>

#include "tandem/common/status.h"
#include "tandem/net/channel_security.h"

namespace tandem::net {

/// A channel to `address` with `args`, insecure or TLS as `security` says.
/// Reads the PEM files; errors name the file.
StatusOr<std::shared_ptr<grpc::Channel>> MakeChannel(const std::string& address, const ChannelSecurity& security,
                                                     grpc::ChannelArguments args);

/// "what: UNAVAILABLE (14) message", plus a hint about TLS when a call could
/// not reach the server (an insecure client at a TLS server, a wrong CA...).
std::string DescribeCallError(const std::string& what, const grpc::Status& status, const ChannelSecurity& security);

}  // namespace tandem::net
