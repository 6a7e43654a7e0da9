// A minimal test runner for the firmware's host tests: TEST(name) { CHECK(...); }
#pragma once

#include <stdint.h>
#include <stdio.h>

namespace check {

typedef void (*TestFn)();
struct Test {
  const char* name;
  TestFn fn;
  Test* next;
};
extern Test* registry;
extern int failures;
struct Register {
  Register(Test* t) { t->next = registry; registry = t; }
};
void fail(const char* file, int line, const char* expr, long long a, long long b, bool show);

}  // namespace check

#define TEST(name)                                                    \
  static void test_##name();                                          \
  static check::Test test_rec_##name = {#name, test_##name, nullptr}; \
  static check::Register test_reg_##name(&test_rec_##name);           \
  static void test_##name()

#define CHECK(cond) \
  do { if (!(cond)) check::fail(__FILE__, __LINE__, #cond, 0, 0, false); } while (0)

#define CHECK_EQ(a, b)                                                                         \
  do {                                                                                         \
    long long va_ = (long long)(a), vb_ = (long long)(b);                                      \
    if (va_ != vb_) check::fail(__FILE__, __LINE__, #a " == " #b, va_, vb_, true);             \
  } while (0)
