#include "tandem/common/crash_report.h"

#include <execinfo.h>
#include <signal.h>
#include <string.h>
#include <unistd.h>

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

void OnFatalSignal(int sig) {
  Write("\n");
  Write(g_program);
  Write(": fatal signal ");
  char digits[8];
  int n = 0;
  for (int v = sig; v > 0 && n < 7; v /= 10) digits[n++] = char('0' + v % 10);
  char number[8];
  for (int i = 0; i < n; ++i) number[i] = digits[n - 1 - i];
  number[n] = '\0';
  Write(number);
  Write(" (");
  Write(sigdescr_np(sig));
  Write("); stack of the thread that got it:\n");
  void* frames[64];
  const int depth = backtrace(frames, 64);
  backtrace_symbols_fd(frames, depth, STDERR_FILENO);
  Write("(addresses: addr2line -e <binary> -f -C <offset>)\n");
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
  action.sa_handler = OnFatalSignal;
  sigemptyset(&action.sa_mask);
  action.sa_flags = SA_RESETHAND | SA_NODEFER;
  for (int sig : {SIGSEGV, SIGBUS, SIGFPE, SIGILL, SIGABRT}) sigaction(sig, &action, nullptr);
}

}  // namespace tandem
