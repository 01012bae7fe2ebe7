// A write-failing shim for the output tests: LD_PRELOAD it into a command and the files whose path
// contains MAGICVO_FAIL_PATH fail, like a disk that fills up or an NFS server that goes away:
//   MAGICVO_FAIL_AT=create  the open that would create or truncate the file fails (ENOSPC);
//   MAGICVO_FAIL_AT=write   writes succeed for MAGICVO_FAIL_AFTER bytes (default 0), then fail
//                           (ENOSPC), the last one short where it crosses the limit;
//   MAGICVO_FAIL_AT=fsync   fsync and fdatasync fail (EIO);
//   MAGICVO_FAIL_AT=close   close fails (EIO; the descriptor is still closed).
// MAGICVO_FAIL_OPEN=K fails only the K-th matching open (1-based; default every one), so that a
// run's first checkpoint is written and its second fails. Whatever else the process writes is
// untouched.
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <fcntl.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>
#include <sys/types.h>
#include <sys/uio.h>
#include <unistd.h>

enum { kMaxFd = 65536 };
static unsigned char failing[kMaxFd];  // 1: this descriptor is one the shim fails
static long long written[kMaxFd];
static long matching_opens;

static const char* setting(const char* name) {
  const char* value = getenv(name);
  return value ? value : "";
}

static int mode_is(const char* mode) { return strcmp(setting("MAGICVO_FAIL_AT"), mode) == 0; }

// 1 when this open is one the shim fails (counting the matching opens).
static int selected(const char* path, int flags) {
  const char* pattern = setting("MAGICVO_FAIL_PATH");
  if (!path || !*pattern || !strstr(path, pattern) || !(flags & (O_WRONLY | O_RDWR))) return 0;
  ++matching_opens;
  const char* which = getenv("MAGICVO_FAIL_OPEN");
  return !which || atol(which) == matching_opens;
}

static int track(int fd, int chosen) {
  if (fd >= 0 && fd < kMaxFd) failing[fd] = (unsigned char)chosen, written[fd] = 0;
  return fd;
}

// The next definition of `name` (libc's, or a sanitizer's interceptor), as `real`.
#define REAL(name, result, parameters)         \
  typedef result(*name##_t) parameters;        \
  static name##_t real = 0; \
  if (!real) real = (name##_t)dlsym(RTLD_NEXT, #name)

static int open_common(const char* name, int dirfd, const char* path, int flags, mode_t mode, int at) {
  const int chosen = selected(path, flags);
  if (chosen && mode_is("create")) {
    errno = ENOSPC;
    return -1;
  }
  int fd;
  if (at) {
    typedef int (*openat_t)(int, const char*, int, ...);
    openat_t real = (openat_t)dlsym(RTLD_NEXT, name);
    fd = real(dirfd, path, flags, mode);
  } else {
    typedef int (*open_t)(const char*, int, ...);
    open_t real = (open_t)dlsym(RTLD_NEXT, name);
    fd = real(path, flags, mode);
  }
  return track(fd, chosen);
}

#define MODE_ARGUMENT                                 \
  mode_t mode = 0;                                    \
  if (flags & (O_CREAT | O_TMPFILE)) {                \
    va_list arguments;                                \
    va_start(arguments, flags);                       \
    mode = (mode_t)va_arg(arguments, int);            \
    va_end(arguments);                                \
  }

int open(const char* path, int flags, ...) { MODE_ARGUMENT return open_common("open", 0, path, flags, mode, 0); }
int open64(const char* path, int flags, ...) { MODE_ARGUMENT return open_common("open64", 0, path, flags, mode, 0); }
int openat(int dirfd, const char* path, int flags, ...) {
  MODE_ARGUMENT return open_common("openat", dirfd, path, flags, mode, 1);
}
int openat64(int dirfd, const char* path, int flags, ...) {
  MODE_ARGUMENT return open_common("openat64", dirfd, path, flags, mode, 1);
}

// How many of `count` bytes may go to `fd` now; -1 (errno ENOSPC) when none may.
static ssize_t allowed(int fd, size_t count) {
  if (fd < 0 || fd >= kMaxFd || !failing[fd] || !mode_is("write")) return (ssize_t)count;
  const long long limit = atoll(setting("MAGICVO_FAIL_AFTER"));
  const long long left = limit - written[fd];
  if (left <= 0) {
    errno = ENOSPC;
    return -1;
  }
  return (ssize_t)((long long)count < left ? (long long)count : left);
}

ssize_t write(int fd, const void* data, size_t count) {
  REAL(write, ssize_t, (int, const void*, size_t));
  const ssize_t may = allowed(fd, count);
  if (may < 0) return -1;
  const ssize_t done = real(fd, data, (size_t)may);
  if (done > 0 && fd < kMaxFd) written[fd] += done;
  return done;
}

static ssize_t pwrite_common(const char* name, int fd, const void* data, size_t count, off_t offset) {
  typedef ssize_t (*pwrite_t)(int, const void*, size_t, off_t);
  pwrite_t real = (pwrite_t)dlsym(RTLD_NEXT, name);
  const ssize_t may = allowed(fd, count);
  if (may < 0) return -1;
  const ssize_t done = real(fd, data, (size_t)may, offset);
  if (done > 0 && fd < kMaxFd) written[fd] += done;
  return done;
}
ssize_t pwrite(int fd, const void* data, size_t count, off_t offset) {
  return pwrite_common("pwrite", fd, data, count, offset);
}
ssize_t pwrite64(int fd, const void* data, size_t count, off_t offset) {
  return pwrite_common("pwrite64", fd, data, count, offset);
}

ssize_t writev(int fd, const struct iovec* parts, int count) {
  REAL(writev, ssize_t, (int, const struct iovec*, int));
  if (fd < 0 || fd >= kMaxFd || !failing[fd] || !mode_is("write")) return real(fd, parts, count);
  ssize_t total = 0;  // one part at a time through write(), which applies the limit
  for (int i = 0; i < count; ++i) {
    const ssize_t done = write(fd, parts[i].iov_base, parts[i].iov_len);
    if (done < 0) return total > 0 ? total : -1;
    total += done;
    if ((size_t)done < parts[i].iov_len) break;
  }
  return total;
}

static int fails_at(int fd, const char* mode) { return fd >= 0 && fd < kMaxFd && failing[fd] && mode_is(mode); }

// fsync and fdatasync: EIO on a failing descriptor, else the next definition's answer.
static int sync_or_fail(int fd, int (*real)(int)) {
  if (fails_at(fd, "fsync")) {
    errno = EIO;
    return -1;
  }
  return real(fd);
}

int fsync(int fd) {
  REAL(fsync, int, (int));
  return sync_or_fail(fd, real);
}

int fdatasync(int fd) {
  REAL(fdatasync, int, (int));
  return sync_or_fail(fd, real);
}

int close(int fd) {
  REAL(close, int, (int));
  const int fail = fails_at(fd, "close");
  if (fd >= 0 && fd < kMaxFd) failing[fd] = 0;
  const int status = real(fd);
  if (fail) {
    errno = EIO;
    return -1;
  }
  return status;
}
