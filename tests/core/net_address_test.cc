// Loopback classification of listen addresses and channel targets: parsed, never prefix-matched.
#include "server/core/net_address.h"

#include <gtest/gtest.h>

#include "server/core/log_text.h"

namespace scanclean {
namespace {

TEST(NetAddressTest, SplitsHostAndPort) {
  absl::StatusOr<HostPort> v4 = SplitHostPort("127.0.0.1:50051");
  ASSERT_TRUE(v4.ok()) << v4.status();
  EXPECT_EQ(v4->host, "127.0.0.1");
  EXPECT_EQ(v4->port, "50051");
  absl::StatusOr<HostPort> v6 = SplitHostPort("[::1]:0");
  ASSERT_TRUE(v6.ok()) << v6.status();
  EXPECT_EQ(v6->host, "::1");
  EXPECT_EQ(v6->port, "0");
  absl::StatusOr<HostPort> any = SplitHostPort(":8080");
  ASSERT_TRUE(any.ok());
  EXPECT_EQ(any->host, "");
  for (const char* bad :
       {"127.0.0.1", "[::1]", "[::1:5", "::1:5", "host:", "host:http", "host:123456", ""}) {
    EXPECT_EQ(SplitHostPort(bad).status().code(), absl::StatusCode::kInvalidArgument) << bad;
  }
}

TEST(NetAddressTest, LoopbackLiteralsAndLocalhostAreLoopback) {
  for (const char* address :
       {"127.0.0.1:0", "127.0.0.1:50051", "127.255.3.4:1", "[::1]:0", "[::ffff:127.0.0.1]:9",
        "localhost:50051", "LocalHost:1", "unix:/tmp/scanclean.sock", "unix-abstract:scanclean"}) {
    EXPECT_TRUE(IsLoopbackAddress(address)) << address;
  }
}

TEST(NetAddressTest, EverythingElseIsNotLoopback) {
  for (const char* address : {
           "127.0.0.1.nip.io:0",   // public DNS maps it to 127.0.0.1; a name is never trusted
           "127.example.com:1",    // starts like a loopback literal
           "localhost.example:1",  // starts like localhost
           "0.0.0.0:50051",        // every interface
           "[::]:50051",           // every interface
           ":50051",               // every interface
           "10.0.0.1:1",           //
           "128.0.0.1:1",          //
           "[::2]:1",              //
           "[::ffff:10.0.0.1]:1",  // v4-mapped, not loopback
           "127.1:1",              // not a dotted quad: not parsed as an address literal
           "0x7f.0.0.1:1",         //
           "127.0.0.1",            // no port: unparsable
           "::1:50051",            // IPv6 without brackets: unparsable
           "[fe80::1%lo]:1",       // a scoped literal
           "dns:///localhost:1",   // a scheme other than unix
       }) {
    EXPECT_FALSE(IsLoopbackAddress(address)) << address;
  }
}

TEST(LogTextTest, EscapesControlCharactersAndBackslashes) {
  EXPECT_EQ(LogSafe("plain name"), "plain name");
  EXPECT_EQ(LogSafe("a\nINFO forged line"), "a\\nINFO forged line");
  EXPECT_EQ(LogSafe("tab\there\r"), "tab\\there\\r");
  EXPECT_EQ(LogSafe(std::string_view("nul\0bell\x07", 9)), "nul\\x00bell\\x07");
  EXPECT_EQ(LogSafe("del\x7f"), "del\\x7f");
  EXPECT_EQ(LogSafe("back\\slash"), "back\\\\slash");
  EXPECT_EQ(LogSafe("caf\xc3\xa9"), "caf\xc3\xa9");  // UTF-8 is printable
  EXPECT_EQ(LogSafe(std::string(300, 'x')), std::string(256, 'x') + "...");
  // A cut never splits a UTF-8 sequence.
  EXPECT_EQ(LogSafe("ab\xc3\xa9", 3), "ab...");
}

TEST(LogTextTest, FindsControlCharacters) {
  EXPECT_FALSE(HasControlCharacters("name-1.2_x y"));
  EXPECT_FALSE(HasControlCharacters("caf\xc3\xa9"));
  EXPECT_TRUE(HasControlCharacters("a\nb"));
  EXPECT_TRUE(HasControlCharacters(std::string_view("a\0b", 3)));
  EXPECT_TRUE(HasControlCharacters("\x1b[31mred"));
  EXPECT_TRUE(HasControlCharacters("\x7f"));
}

}  // namespace
}  // namespace scanclean
