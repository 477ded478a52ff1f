// A free TCP port on 127.0.0.1 for a test's rendezvous store.
#ifndef MDF_TESTS_MODEL_TRAIN_LOOPBACK_PORT_H_
#define MDF_TESTS_MODEL_TRAIN_LOOPBACK_PORT_H_

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

namespace mdf::train::testing {

// A port the kernel just handed out and released; 0 on failure. Another
// process could take it before the test binds it again, which loopback
// tests accept.
inline int FreeLoopbackPort() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) return 0;
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  addr.sin_port = 0;
  socklen_t len = sizeof(addr);
  int port = 0;
  if (::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) == 0 &&
      ::getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len) == 0) {
    port = ntohs(addr.sin_port);
  }
  ::close(fd);
  return port;
}

}  // namespace mdf::train::testing

#endif  // MDF_TESTS_MODEL_TRAIN_LOOPBACK_PORT_H_
