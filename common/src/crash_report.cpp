#include "tandem/common/crash_report.h"

#include <execinfo.h>
#include <fcntl.h>
#include <signal.h>
#include <ucontext.h>
#include <string.h>
#include <unistd.h>

#include <cstdint>
#include <initializer_list>

namespace tandem {
namespace {

const char* g_program = "tandem";

// Only async-signal-safe calls below: write, backtrace_symbols_fd (after
// backtrace was called once outside the handler, so libgcc is loaded),
// sigaction, raise.
void Write(const char* s) {
  if (s) (void)!write(STDERR_FILENO, s, strlen(s));
}

void WriteNumber(unsigned long long v, int base) {
  char digits[24];
  int n = 0;
  do {
    const int d = int(v % unsigned(base));
    digits[n++] = char(d < 10 ? '0' + d : 'a' + d - 10);
    v /= unsigned(base);
  } while (v > 0 && n < 23);
  char out[26];
  int k = 0;
  if (base == 16) out[k++] = '0', out[k++] = 'x';
  while (n > 0) out[k++] = digits[--n];
  out[k] = '\0';
  Write(out);
}

// The executable mappings of the process (to turn the addresses above into
// file offsets for addr2line), copied from /proc/self/maps line by line.
void WriteExecutableMappings() {
  const int fd = open("/proc/self/maps", O_RDONLY | O_CLOEXEC);
  if (fd < 0) return;
  Write("executable mappings:\n");
  char buffer[4096], line[512];
  size_t used = 0;
  ssize_t got;
  while ((got = read(fd, buffer, sizeof(buffer))) > 0) {
    for (ssize_t i = 0; i < got; ++i) {
      if (used < sizeof(line) - 2) line[used++] = buffer[i];
      if (buffer[i] != '\n') continue;
      line[used] = '\0';
      // "start-end perms offset dev inode path": keep r-xp lines.
      const char* space = strchr(line, ' ');
      if (space && space[3] == 'x') Write(line);
      used = 0;
    }
  }
  close(fd);
}

void OnFatalSignal(int sig, siginfo_t* info, void* context) {
  Write("\n");
  Write(g_program);
  Write(": fatal signal ");
  WriteNumber((unsigned long long)sig, 10);
  Write(" (");
  Write(sigdescr_np(sig));
  Write(")");
  if (info && (sig == SIGSEGV || sig == SIGBUS)) {
    Write(" at address ");
    WriteNumber((unsigned long long)(uintptr_t)info->si_addr, 16);
  }
#if defined(__x86_64__)
  if (context) {
    Write("; pc ");
    WriteNumber((unsigned long long)static_cast<const ucontext_t*>(context)->uc_mcontext.gregs[REG_RIP], 16);
  }
#endif
  Write("; stack of the thread that got it:\n");
  void* frames[64];
  const int depth = backtrace(frames, 64);
  backtrace_symbols_fd(frames, depth, STDERR_FILENO);
  WriteExecutableMappings();
#if defined(__x86_64__)
  // At a call into a bad address the return address is on top of the stack
  // (read last: a corrupt stack pointer faults here, after the stack is out).
  if (context) {
    const unsigned long long sp = (unsigned long long)static_cast<const ucontext_t*>(context)->uc_mcontext.gregs[REG_RSP];
    Write("return address on top of the stack ");
    WriteNumber(sp ? *reinterpret_cast<const unsigned long long*>(sp) : 0ull, 16);
    Write("\n");
  }
#else
  (void)context;
#endif

  Write("(to a source line: addr2line -e <file> -f -C <address - mapping start + offset>)\n");
  // SA_RESETHAND restored the default action: re-raise to end as before.
  raise(sig);
}

}  // namespace

void InstallCrashReport(const char* program) {
  g_program = program;
  void* warm[1];
  (void)backtrace(warm, 1);  // loads the unwinder now, not inside the handler
  struct sigaction action;
  memset(&action, 0, sizeof(action));
  action.sa_sigaction = OnFatalSignal;
  sigemptyset(&action.sa_mask);
  action.sa_flags = SA_SIGINFO | SA_RESETHAND | SA_NODEFER | SA_ONSTACK;
  // The installing thread reports on a stack of its own, so a stack
  // overflow there is reported too (other threads use their own stacks).
  static char alternate[1 << 16];
  stack_t stack;
  memset(&stack, 0, sizeof(stack));
  stack.ss_sp = alternate;
  stack.ss_size = sizeof(alternate);
  (void)sigaltstack(&stack, nullptr);
  for (int sig : {SIGSEGV, SIGBUS, SIGFPE, SIGILL, SIGABRT}) sigaction(sig, &action, nullptr);
}

}  // namespace tandem
