// Run-time dispatch of the hot kernels: in a portable (x86-64 baseline) build GCC compiles a
// function marked OPTISTRAIN_CLONES three times (AVX-512, AVX2, baseline) and picks one per CPU
// at load time through an ifunc (toolchain.md §7: this recovers the -march=native speed). Other
// compilers and targets, and builds with -DOPTISTRAIN_NO_CLONES, get the plain function.
// OPTISTRAIN_HAS_CLONES says which: kernels that need a different body per instruction set (the
// correlation's lane width) dispatch by hand with target attributes where it is 1.
#pragma once

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && __GNUC__ >= 11 && \
    !defined(OPTISTRAIN_NO_CLONES)
#define OPTISTRAIN_HAS_CLONES 1
#define OPTISTRAIN_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define OPTISTRAIN_HAS_CLONES 0
#define OPTISTRAIN_CLONES
#endif
