// A fatal signal (SIGSEGV, SIGBUS, SIGFPE, SIGILL, SIGABRT) prints the
// program's name, the signal and the stack of the thread that got it to
// stderr, then ends the process with that signal as before (so the exit
// status and any core dump are unchanged). For servers and benchmarks that
// run where no debugger is at hand.
#pragma once

namespace tandem {

/// Installs the handler for this process; `program` (kept, not copied:
/// pass a string literal) names it in the report. Safe to call more than once.
void InstallCrashReport(const char* program);

}  // namespace tandem
