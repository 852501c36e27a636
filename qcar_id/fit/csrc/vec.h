/* The lane vectors the compiled passes share (csrc/tdpass.c, csrc/fdpass.c); put in place
   of their #include "vec.h" by qcar_id/fit/_compile.py c_source, so an object's cache key
   covers it.  GCC/clang vector extensions, VW doubles a vector (8 with AVX-512, 4 with AVX,
   2 otherwise; a #define VW before it chooses).  The seven parameters are lanes 0..6 of the
   first PW lanes, lane 7 a zero pad (NV0 vectors); further columns start at lane PW. */
#include <math.h>
#include <stdint.h>
#include <string.h>
#define NP 7
#ifdef VW
#elif defined(__AVX512F__)
#define VW 8
#elif defined(__AVX__)
#define VW 4
#else
#define VW 2
#endif
#define PW 8                                  /* lanes of the parameter block */
#define NV0 (PW / VW)                         /* its vectors */
typedef double vd __attribute__((vector_size(VW * 8), may_alias));
/* x in every lane */
static inline vd bc(double x) { vd r; for (int i = 0; i < VW; ++i) r[i] = x; return r; }

/* lane of external column j */
#define LANE(j) ((j) < NP ? (j) : PW + (j) - NP)
