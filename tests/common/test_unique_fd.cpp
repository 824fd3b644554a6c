// UniqueFd closes what it owns exactly once: on destruction, on reset and on move-assign,
// and never what it released or moved away.
#include "common/unique_fd.h"

#include <fcntl.h>
#include <unistd.h>

#include <gtest/gtest.h>

namespace nf {
namespace {

bool is_open(int fd) { return fcntl(fd, F_GETFD) != -1; }

TEST(UniqueFd, ClosesOnDestructionResetAndMoveAssign) {
  int p[2];
  ASSERT_EQ(pipe(p), 0);
  const int a = p[0], b = p[1];
  {
    UniqueFd fa(a);
    EXPECT_TRUE(fa);
    EXPECT_EQ(fa.get(), a);
  }
  EXPECT_FALSE(is_open(a));

  UniqueFd fb(b);
  fb.reset();
  EXPECT_FALSE(is_open(b));
  EXPECT_FALSE(fb);

  ASSERT_EQ(pipe(p), 0);
  UniqueFd x(p[0]), y(p[1]);
  x = std::move(y);  // closes p[0], takes p[1]
  EXPECT_FALSE(is_open(p[0]));
  EXPECT_TRUE(is_open(p[1]));
  EXPECT_EQ(x.get(), p[1]);
  EXPECT_FALSE(y);
}

TEST(UniqueFd, ReleasedAndMovedFromDescriptorsStayOpen) {
  int p[2];
  ASSERT_EQ(pipe(p), 0);
  int kept;
  {
    UniqueFd f(p[0]);
    kept = f.release();
  }
  EXPECT_TRUE(is_open(kept));
  ::close(kept);
  {
    UniqueFd g(p[1]);
    UniqueFd h(std::move(g));
    EXPECT_EQ(h.get(), p[1]);
    EXPECT_EQ(g.get(), -1);
  }
  EXPECT_FALSE(is_open(p[1]));
}

}  // namespace
}  // namespace nf
