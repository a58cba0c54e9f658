// The compiled CPU rasteriser of the `gaussians` backend: EWA projection with SH colour, depth
// sort and tile binning, front-to-back alpha compositing, and the backward passes of the
// projection and the compositing; multi-threaded across Gaussians and screen tiles.
//
// It computes what backends/gaussians/raster.py computes (the reference, to float rounding):
// the same binning order (tile, then depth), the same alpha (log-alpha clamped at
// log 0.99, skipped below log 1/255) and the same early stop (a tile stops at the end of a
// pass, passes of `chunk` Gaussians doubling up to `growth * chunk`, once all its pixels'
// transmittance is <= T_MIN). Plain C ABI (called through ctypes with tensor data pointers):
// no torch headers, so it builds in seconds with any C++17 compiler.
//
// Per-Gaussian features, row-major [M, 10]: u, v (pixels), a, b, c (conic of the inverse 2-D
// covariance [[a, b], [b, c]]), log-opacity, r, g, b, depth.
#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <thread>
#include <vector>
#if defined(__x86_64__) || defined(_M_X64)
#include <xmmintrin.h>
#include <pmmintrin.h>
#ifdef __AVX__
#include <immintrin.h>
#endif
#define UGNA_HAVE_MXCSR 1
#endif

namespace {

constexpr int NF = 10;  // features per Gaussian
constexpr float ALPHA_MIN = 1.0f / 255.0f;
constexpr float ALPHA_MAX = 0.99f;
constexpr float T_MIN = 1e-4f;
const float LOG_ALPHA_MIN = std::log(ALPHA_MIN);
const float LOG_ALPHA_MAX = std::log(ALPHA_MAX);
constexpr int MAX_TILE_PIXELS = 32 * 32;

// Eight pixels at a time, in GCC / Clang vector extensions (AVX2 where the build targets
// it, two SSE halves otherwise): the loops below do not depend on the auto-vectoriser.
constexpr int L = 8;
typedef float vf __attribute__((vector_size(4 * L)));
typedef int32_t vi __attribute__((vector_size(4 * L)));

inline vf splat(float x) { return vf{} + x; }
inline vf vmin(vf a, vf b) { return a < b ? a : b; }
inline vf vmax(vf a, vf b) { return a > b ? a : b; }
inline float hsum(vf x) {
  float s = 0.0f;
  for (int i = 0; i < L; ++i) s += x[i];
  return s;
}

// out[i] = hsum(v[i]) for eight vectors at once (a transpose by horizontal adds on AVX).
inline void hsum8(const vf* v, float* out) {
#ifdef __AVX__
  __m256 x[8];
  std::memcpy(x, v, sizeof(x));
  const __m256 b0 = _mm256_hadd_ps(_mm256_hadd_ps(x[0], x[1]), _mm256_hadd_ps(x[2], x[3]));
  const __m256 b1 = _mm256_hadd_ps(_mm256_hadd_ps(x[4], x[5]), _mm256_hadd_ps(x[6], x[7]));
  _mm256_storeu_ps(out, _mm256_add_ps(_mm256_permute2f128_ps(b0, b1, 0x20),
                                      _mm256_permute2f128_ps(b0, b1, 0x31)));
#else
  for (int i = 0; i < 8; ++i) out[i] = hsum(v[i]);
#endif
}

// exp(x) for x in [log(1/255) - 1, log 0.99] (all the rasteriser needs): x = n ln2 + r,
// |r| <= ln2 / 2, exp(r) by its degree-7 Taylor polynomial (relative error < 2e-8 there),
// 2^n by building the float's exponent; n rounded by the 1.5 * 2^23 trick.
inline vf exp_small(vf x) {
  const vf magic = splat(12582912.0f);
  const vf n = (x * 1.44269504088896341f + magic) - magic;
  const vf r = (x - n * 0.693145751953125f) - n * 1.42860682030941723e-6f;
  vf p = splat(1.98412698412698413e-4f);
  p = p * r + 1.38888888888888889e-3f;
  p = p * r + 8.33333333333333333e-3f;
  p = p * r + 4.16666666666666667e-2f;
  p = p * r + 1.66666666666666667e-1f;
  p = p * r + 0.5f;
  p = p * r + 1.0f;
  p = p * r + 1.0f;
  const vi e = (__builtin_convertvector(n, vi) + 127) << 23;
  vf scale;
  std::memcpy(&scale, &e, sizeof(scale));
  return p * scale;
}

// Denormal transmittances (products of many 1 - alpha) are flushed to zero while a worker
// runs: they change nothing above 1e-30 and cost x86 cores a hundredfold.
struct FlushDenormals {
#ifdef UGNA_HAVE_MXCSR
  unsigned int saved;
  FlushDenormals() : saved(_mm_getcsr()) { _mm_setcsr(saved | 0x8040); }
  ~FlushDenormals() { _mm_setcsr(saved); }
#endif
};

// work(item, worker) for items 0..n-1 on `threads` threads: handed out as they free up, or
// with `fixed`, worker w takes items w, w + threads, ... (so that what each worker sums, and
// so the result, does not depend on timing).
template <class F>
void parallel_tiles(int n_tiles, int threads, F&& work, bool fixed = false) {
  std::atomic<int> next{0};
  threads = std::max(1, std::min(threads, n_tiles));
  auto run = [&](int worker) {
    FlushDenormals ftz;
    if (fixed) {
      for (int t = worker; t < n_tiles; t += threads) work(t, worker);
    } else {
      for (int t; (t = next.fetch_add(1)) < n_tiles;) work(t, worker);
    }
  };
  std::vector<std::thread> pool;
  for (int w = 1; w < threads; ++w) pool.emplace_back(run, w);
  run(0);
  for (auto& th : pool) th.join();
}

// f(begin, end) over [0, n) in blocks of `per`, the blocks handed to `threads` threads.
template <class F>
void for_each_block(int64_t n, int64_t per, int threads, F&& f) {
  parallel_tiles(static_cast<int>((n + per - 1) / per), threads, [&](int blk, int) {
    f(blk * per, std::min(n, (blk + 1) * per));
  });
}

struct Tiling {
  int width, height, tile, ntx, nty;
  Tiling(int w, int h, int t) : width(w), height(h), tile(t), ntx((w + t - 1) / t),
                                nty((h + t - 1) / t) {}
  int count() const { return ntx * nty; }
};

// Per Gaussian, the half extents (ex, ey, pixels) of the ellipse outside which its alpha is
// below ALPHA_MIN: q(d) = d^T [[a, b], [b, c]] d <= s = 2 (log-opacity - log ALPHA_MIN)
// reaches |dx| <= sqrt(s c / det), |dy| <= sqrt(s a / det). Widened by a relative and an
// absolute margin far above float rounding, so that no pixel whose alpha the reference
// computes as >= ALPHA_MIN is skipped; -1 = it reaches no pixel; +inf = not bounded (a conic
// that is not positive definite: every pixel is evaluated). Returns ext [2 m] for the
// Gaussians of feats [m, 10], in `threads` threads.
std::vector<float> alpha_extents(const float* feats, int64_t m, int threads) {
  std::vector<float> ext(2 * static_cast<size_t>(m));
  for_each_block(m, 4096, threads, [&](int64_t i0, int64_t i1) {
    for (int64_t i = i0; i < i1; ++i) {
      const float* f = feats + i * NF;
      const double s = 2.0 * (static_cast<double>(f[5]) - LOG_ALPHA_MIN);
      const double det = static_cast<double>(f[2]) * f[4] - static_cast<double>(f[3]) * f[3];
      float* e = ext.data() + 2 * i;
      if (s < 0.0) {
        e[0] = e[1] = -1.0f;
      } else if (det > 0.0 && f[2] > 0.0f && f[4] > 0.0f) {
        e[0] = static_cast<float>(std::sqrt(s * f[4] / det) * 1.001 + 0.01);
        e[1] = static_cast<float>(std::sqrt(s * f[2] / det) * 1.001 + 0.01);
      } else {
        e[0] = e[1] = INFINITY;
      }
    }
  });
  return ext;
}

// The Gaussians of one tile's range, structure of arrays, in depth order, with their alpha
// extents (`alpha_extents`).
struct TileGaussians {
  static constexpr int64_t PREFETCH = 16;
  std::vector<float> u, v, a, b, c, lo, ex, ey, col[4];
  void load(const float* feats, const float* ext, const int64_t* gids, int64_t begin,
            int64_t n) {
    for (auto* x : {&u, &v, &a, &b, &c, &lo, &ex, &ey}) x->resize(n);
    for (auto& x : col) x.resize(n);
    for (int64_t k = 0; k < n; ++k) {
      if (k + PREFETCH < n) {  // the rows are scattered: fetch ahead
        const int64_t ahead = gids[begin + k + PREFETCH];
        __builtin_prefetch(feats + ahead * NF);
        __builtin_prefetch(ext + 2 * ahead);
      }
      const int64_t i = gids[begin + k];
      const float* f = feats + i * NF;
      u[k] = f[0]; v[k] = f[1]; a[k] = f[2]; b[k] = f[3]; c[k] = f[4]; lo[k] = f[5];
      col[0][k] = f[6]; col[1][k] = f[7]; col[2][k] = f[8]; col[3][k] = f[9];
      ex[k] = ext[2 * i]; ey[k] = ext[2 * i + 1];
    }
  }
};

constexpr int MAX_VECS = MAX_TILE_PIXELS / L;

// One tile's pixels, L per vector (row-major inside the tile; tile * tile is a multiple of
// L for the tile sizes allowed, 8, 16, 32).
struct TilePixels {
  alignas(64) vf x[MAX_VECS], y[MAX_VECS];
  int nv, x0, y0;
  TilePixels(const Tiling& g, int t) : nv(g.tile * g.tile / L), x0((t % g.ntx) * g.tile),
                                       y0((t / g.ntx) * g.tile) {
    for (int p = 0; p < g.tile * g.tile; ++p) {
      x[p / L][p % L] = static_cast<float>(x0 + p % g.tile);
      y[p / L][p % L] = static_cast<float>(y0 + p / g.tile);
    }
  }
  // image offset of pixel p, or -1 outside the image
  int64_t offset(const Tiling& g, int p) const {
    const int xx = x0 + p % g.tile, yy = y0 + p / g.tile;
    return xx < g.width && yy < g.height ? static_cast<int64_t>(yy) * g.width + xx : -1;
  }
};

// The vectors of a tile (rows of L pixels) that Gaussian k of G can reach: rows r0..r1,
// vectors q0..q1 of each row (vector j = r * per_row + q). False when it reaches none.
struct VecRange {
  int r0, r1, q0, q1, per_row;
  VecRange(const TileGaussians& G, int64_t k, const TilePixels& px, int tile) : per_row(tile / L) {
    r0 = 0; r1 = tile - 1; q0 = 0; q1 = per_row - 1;
    const float ex = G.ex[k], ey = G.ey[k];
    if (ex < 0.0f) { r1 = -1; return; }
    if (std::isinf(ey)) return;
    const float t = static_cast<float>(tile);
    const float ylo = clampf(G.v[k] - ey - px.y0, -1.0f, t);
    const float yhi = clampf(G.v[k] + ey - px.y0, -1.0f, t);
    const float xlo = clampf(G.u[k] - ex - px.x0, -1.0f, t);
    const float xhi = clampf(G.u[k] + ex - px.x0, -1.0f, t);
    r0 = std::max(0, static_cast<int>(std::ceil(ylo)));
    r1 = std::min(tile - 1, static_cast<int>(std::floor(yhi)));
    q0 = std::max(0, static_cast<int>(std::floor(xlo / L)));
    q1 = std::min(per_row - 1, static_cast<int>(std::floor(xhi / L)));
  }
  // x clamped to [lo, hi]; NaN -> lo
  static float clampf(float x, float lo, float hi) { return x >= lo ? (x <= hi ? x : hi) : lo; }
};

// Whether any lane of a comparison's mask is set.
inline bool any(vi mask) {
#ifdef __AVX__
  __m256 m;
  std::memcpy(&m, &mask, sizeof(m));
  return _mm256_movemask_ps(m) != 0;
#else
  int32_t x = 0;
  for (int i = 0; i < L; ++i) x |= mask[i];
  return x != 0;
#endif
}

inline vf log_alpha(vf dx, vf dy, float a, float b, float c, float lo) {
  return lo - 0.5f * (a * dx * dx + c * dy * dy) - b * dx * dy;
}

// Log-alpha of a Gaussian at L pixels (dx, dy from its mean) and its alpha with the
// reference's clamp (log 0.99) and cut (alpha 0 below 1/255).
struct Alpha {
  vf la, alpha;
  explicit Alpha(vf log_alpha) : la(log_alpha) {
    const vf e = exp_small(vmin(vmax(la, splat(LOG_ALPHA_MIN - 1.0f)), splat(LOG_ALPHA_MAX)));
    alpha = la >= LOG_ALPHA_MIN ? e : vf{};
  }
};

// The pass schedule of the reference: passes [s, s + span), span doubling up to growth*chunk;
// calls pass(s, e) and stops after a pass when saturated() or the tile is exhausted.
template <class Pass, class Saturated>
int64_t run_passes(int64_t n, int chunk, int growth, Pass&& pass, Saturated&& saturated) {
  int64_t s = 0, span = chunk;
  while (true) {
    const int64_t e = std::min(s + span, n);
    pass(s, e);
    s += span;
    span = std::min<int64_t>(2 * span, static_cast<int64_t>(growth) * chunk);
    if (n <= s || saturated()) break;
  }
  return std::min(s, n);
}

}  // namespace

extern "C" {

int ugna_gs_abi_version() { return 3; }

// Binning: `order` [M] are the drawn Gaussians' indices sorted front to back; rect [M, 4]
// their tile rectangles (x0, x1, y0, y1, inclusive) in the same order. Writes offsets [T + 1]
// (tile t's pairs are gids[offsets[t]:offsets[t + 1]]) and gids [sum of rect areas], each
// tile's in depth order: the reference's sort by (tile, depth rank).
void ugna_gs_bin(int64_t m, const int64_t* order, const int64_t* rect, int n_tiles, int ntx,
                 int64_t* offsets, int64_t* gids) {
  std::vector<int64_t> fill(n_tiles + 1, 0);
  for (int64_t i = 0; i < m; ++i) {
    const int64_t* r = rect + 4 * i;
    for (int64_t y = r[2]; y <= r[3]; ++y)
      for (int64_t x = r[0]; x <= r[1]; ++x) ++fill[y * ntx + x + 1];
  }
  for (int t = 0; t < n_tiles; ++t) fill[t + 1] += fill[t];
  std::memcpy(offsets, fill.data(), sizeof(int64_t) * (n_tiles + 1));
  for (int64_t i = 0; i < m; ++i) {
    const int64_t* r = rect + 4 * i;
    for (int64_t y = r[2]; y <= r[3]; ++y)
      for (int64_t x = r[0]; x <= r[1]; ++x) gids[fill[y * ntx + x]++] = order[i];
  }
}

// The drawn Gaussians front to back and their tile rectangles (the reference's `tile_rects`
// and its stable depth sort, `raster.bin_tiles`): of the m Gaussians (means2d [m, 2], radii
// [m], depths [m]) those with radius > 0 whose disc reaches the image, sorted by depth
// (stable: ties keep index order; an LSD radix sort on the floats' order-preserving bits).
// Writes their indices to order [m'] and rect [m', 4] (x0, x1, y0, y1 inclusive), the number
// of (tile, Gaussian) pairs to *pairs, and returns m'.
int64_t ugna_gs_rects(int64_t m, const float* means2d, const float* radii, const float* depths,
                      int width, int height, int tile, int64_t* order, int64_t* rect,
                      int64_t* pairs) {
  const int ntx = (width + tile - 1) / tile, nty = (height + tile - 1) / tile;
  const float ft = static_cast<float>(tile);
  std::vector<uint32_t> key, key2;
  std::vector<int64_t> idx, idx2;
  key.reserve(m);
  idx.reserve(m);
  for (int64_t i = 0; i < m; ++i) {
    const float r = radii[i], u = means2d[2 * i], v = means2d[2 * i + 1];
    if (!(r > 0.0f && u + r >= 0.0f && u - r <= static_cast<float>(width - 1)
          && v + r >= 0.0f && v - r <= static_cast<float>(height - 1)))
      continue;
    uint32_t bits;
    std::memcpy(&bits, depths + i, sizeof(bits));
    key.push_back(bits & 0x80000000u ? ~bits : bits | 0x80000000u);
    idx.push_back(i);
  }
  const size_t n = idx.size();
  key2.resize(n);
  idx2.resize(n);
  for (int shift = 0; shift < 32; shift += 8) {
    size_t count[257] = {0};
    for (size_t i = 0; i < n; ++i) ++count[((key[i] >> shift) & 0xffu) + 1];
    if (n > 0 && count[((key[0] >> shift) & 0xffu) + 1] == n) continue;  // one bucket: no-op
    for (int b = 0; b < 256; ++b) count[b + 1] += count[b];
    for (size_t i = 0; i < n; ++i) {
      const size_t dst = count[(key[i] >> shift) & 0xffu]++;
      key2[dst] = key[i];
      idx2[dst] = idx[i];
    }
    key.swap(key2);
    idx.swap(idx2);
  }
  auto cell = [ft](float x, int hi) {
    const float q = std::floor(x / ft);
    return static_cast<int64_t>(q < 0.0f ? 0.0f : (q > static_cast<float>(hi) ? hi : q));
  };
  int64_t total = 0;
  for (size_t k = 0; k < n; ++k) {
    const int64_t i = idx[k];
    const float r = radii[i], u = means2d[2 * i], v = means2d[2 * i + 1];
    int64_t* out = rect + 4 * k;
    out[0] = cell(u - r, ntx - 1);
    out[1] = cell(u + r, ntx - 1);
    out[2] = cell(v - r, nty - 1);
    out[3] = cell(v + r, nty - 1);
    total += (out[1] - out[0] + 1) * (out[3] - out[2] + 1);
    order[k] = i;
  }
  *pairs = total;
  return static_cast<int64_t>(n);
}

// Forward compositing of feats [m, 10]. out_rgbd [H, W, 4] (colour without background,
// alpha-weighted depth), out_trans [H, W], n_done [T] (Gaussians each tile composited, for
// the backward pass).
void ugna_gs_forward(int width, int height, int tile, int chunk, int growth, int64_t m,
                     const float* feats, const int64_t* offsets, const int64_t* gids,
                     float* out_rgbd, float* out_trans, int64_t* n_done, int threads) {
  const Tiling g(width, height, tile);
  std::vector<TileGaussians> scratch(std::max(1, threads));
  const std::vector<float> ext = alpha_extents(feats, m, threads);
  parallel_tiles(g.count(), threads, [&](int t, int worker) {
    const TilePixels px(g, t);
    const int nv = px.nv;
    alignas(64) vf T[MAX_VECS], acc[4][MAX_VECS];
    for (int j = 0; j < nv; ++j) {
      T[j] = splat(1.0f);
      for (auto& x : acc) x[j] = vf{};
    }
    const int64_t begin = offsets[t], n = offsets[t + 1] - begin;
    int64_t done = 0;
    if (n > 0) {
      TileGaussians& G = scratch[worker];
      G.load(feats, ext.data(), gids, begin, n);
      done = run_passes(n, chunk, growth, [&](int64_t s, int64_t e) {
        for (int64_t k = s; k < e; ++k) {
          const float u = G.u[k], v = G.v[k], a = G.a[k], b = G.b[k], c = G.c[k], lo = G.lo[k];
          const float c0 = G.col[0][k], c1 = G.col[1][k], c2 = G.col[2][k], c3 = G.col[3][k];
          const VecRange rg(G, k, px, tile);
          for (int r = rg.r0; r <= rg.r1; ++r)
            for (int j = r * rg.per_row + rg.q0; j <= r * rg.per_row + rg.q1; ++j) {
              const vf la = log_alpha(px.x[j] - u, px.y[j] - v, a, b, c, lo);
              if (!any(la >= LOG_ALPHA_MIN)) continue;  // all alphas 0: nothing changes
              const Alpha al(la);
              const vf w = T[j] * al.alpha;
              acc[0][j] += w * c0; acc[1][j] += w * c1; acc[2][j] += w * c2;
              acc[3][j] += w * c3;
              T[j] *= 1.0f - al.alpha;
            }
        }
      }, [&] {
        for (int j = 0; j < nv; ++j)
          for (int i = 0; i < L; ++i) if (T[j][i] > T_MIN) return false;
        return true;
      });
    }
    n_done[t] = done;
    for (int p = 0; p < tile * tile; ++p) {
      const int64_t o = px.offset(g, p);
      if (o < 0) continue;
      for (int ch = 0; ch < 4; ++ch) out_rgbd[4 * o + ch] = acc[ch][p / L][p % L];
      out_trans[o] = T[p / L][p % L];
    }
  });
}

// Backward compositing: given the forward's outputs and the loss gradients g_rgbd [H, W, 4],
// g_trans [H, W], accumulates d loss / d feature into g_feats [M, 10] (zeroed by the caller).
// Walks each tile front to back again: the transmittance before Gaussian k is rebuilt by
// multiplication, the light behind it is the forward's total minus the running sum, so
// nothing is divided by a vanishing transmittance.
void ugna_gs_backward(int width, int height, int tile, int64_t m, const float* feats,
                      const int64_t* offsets, const int64_t* gids, const int64_t* n_done,
                      const float* out_rgbd, const float* out_trans, const float* g_rgbd,
                      const float* g_trans, float* g_feats, int threads) {
  const Tiling g(width, height, tile);
  threads = std::max(1, std::min(threads, g.count()));
  std::vector<std::vector<float>> grads(threads);
  for (int w = 1; w < threads; ++w) grads[w].assign(static_cast<size_t>(m) * NF, 0.0f);
  std::vector<TileGaussians> scratch(threads);
  const std::vector<float> ext = alpha_extents(feats, m, threads);
  parallel_tiles(g.count(), threads, [&](int t, int worker) {
    const int64_t begin = offsets[t], n = n_done[t];
    if (n <= 0) return;
    float* G_out = worker == 0 ? g_feats : grads[worker].data();
    const TilePixels px(g, t);
    alignas(64) vf T[MAX_VECS], acc[4][MAX_VECS], tot[4][MAX_VECS], dF[4][MAX_VECS],
        TdT[MAX_VECS];
    for (int p = 0; p < tile * tile; ++p) {
      const int64_t o = px.offset(g, p);
      const int j = p / L, i = p % L;
      for (int ch = 0; ch < 4; ++ch) {
        tot[ch][j][i] = o < 0 ? 0.0f : out_rgbd[4 * o + ch];
        dF[ch][j][i] = o < 0 ? 0.0f : g_rgbd[4 * o + ch];
        acc[ch][j][i] = 0.0f;
      }
      TdT[j][i] = o < 0 ? 0.0f : out_trans[o] * g_trans[o];
      T[j][i] = 1.0f;
    }
    TileGaussians& G = scratch[worker];
    G.load(feats, ext.data(), gids, begin, n);
    for (int64_t k = 0; k < n; ++k) {
      if (k + 4 < n) __builtin_prefetch(G_out + gids[begin + k + 4] * NF, 1);  // scattered rows
      const float u = G.u[k], v = G.v[k], a = G.a[k], b = G.b[k], c = G.c[k], lo = G.lo[k];
      const float f0 = G.col[0][k], f1 = G.col[1][k], f2 = G.col[2][k], f3 = G.col[3][k];
      vf gu{}, gv{}, ga{}, gb{}, gc{}, glo{}, g0{}, g1{}, g2{}, g3{};
      bool touched = false;
      const VecRange rg(G, k, px, tile);
      for (int r = rg.r0; r <= rg.r1; ++r)
      for (int j = r * rg.per_row + rg.q0; j <= r * rg.per_row + rg.q1; ++j) {
        const vf dx = px.x[j] - u, dy = px.y[j] - v;
        const vf la = log_alpha(dx, dy, a, b, c, lo);
        if (!any(la >= LOG_ALPHA_MIN)) continue;  // all alphas 0: no gradient, T unchanged
        touched = true;
        const Alpha al(la);
        const vf tp = T[j], w = tp * al.alpha;
        const vf a0 = acc[0][j] + w * f0, a1 = acc[1][j] + w * f1;
        const vf a2 = acc[2][j] + w * f2, a3 = acc[3][j] + w * f3;
        acc[0][j] = a0; acc[1][j] = a1; acc[2][j] = a2; acc[3][j] = a3;
        g0 += w * dF[0][j]; g1 += w * dF[1][j]; g2 += w * dF[2][j]; g3 += w * dF[3][j];
        const vf fd = f0 * dF[0][j] + f1 * dF[1][j] + f2 * dF[2][j] + f3 * dF[3][j];
        const vf behind = (tot[0][j] - a0) * dF[0][j] + (tot[1][j] - a1) * dF[1][j]
                        + (tot[2][j] - a2) * dF[2][j] + (tot[3][j] - a3) * dF[3][j];
        const vf one_minus = 1.0f - al.alpha;
        const vf d_alpha = tp * fd - (behind + TdT[j]) / one_minus;
        // d alpha / d log-alpha = alpha inside the clamp range, 0 where clamped or cut
        const vf dla = al.la <= LOG_ALPHA_MAX ? d_alpha * al.alpha : vf{};
        glo += dla;
        gu += dla * (a * dx + b * dy);
        gv += dla * (b * dx + c * dy);
        ga -= 0.5f * dla * dx * dx;
        gb -= dla * dx * dy;
        gc -= 0.5f * dla * dy * dy;
        T[j] = tp * one_minus;
      }
      if (!touched) continue;  // it reached no pixel of this tile: no gradient
      const vf grad[8] = {gu, gv, ga, gb, gc, glo, g0, g1};
      float sums[8];
      hsum8(grad, sums);
      float* out = G_out + gids[begin + k] * NF;
      for (int f = 0; f < 8; ++f) out[f] += sums[f];
      out[8] += hsum(g2); out[9] += hsum(g3);
    }
  }, /*fixed=*/true);
  for (int w = 1; w < threads; ++w) {
    const float* src = grads[w].data();
    for (int64_t i = 0; i < m * NF; ++i) g_feats[i] += src[i];
  }
}

}  // extern "C"

// ---- projection: EWA splatting and SH colour (the reference's `project`, `covariances`,
// `sh_colours`), per Gaussian, and their backward pass -----------------------------------

namespace {

constexpr float SH_C0 = 0.28209479177387814f, SH_C1 = 0.4886025119029199f;
constexpr float SH_C2[5] = {1.0925484305920792f, -1.0925484305920792f, 0.31539156525252005f,
                            -1.0925484305920792f, 0.5462742152960396f};
constexpr float SH_C3[7] = {-0.5900435899266435f, 2.890611442640554f, -0.4570457994644658f,
                            0.3731763325901154f, -0.4570457994644658f, 1.445305721320277f,
                            -0.5900435899266435f};

// The SH basis at unit direction (x, y, z) up to `degree`: out[16] (unused bands 0), and
// with grad != nullptr its derivatives d out[k] / d (x, y, z) in grad[k][3].
void sh_basis(int degree, float x, float y, float z, float* out, float (*grad)[3]) {
  for (int k = 0; k < 16; ++k) {
    out[k] = 0.0f;
    if (grad) grad[k][0] = grad[k][1] = grad[k][2] = 0.0f;
  }
  auto set = [&](int k, float v, float gx, float gy, float gz) {
    out[k] = v;
    if (grad) { grad[k][0] = gx; grad[k][1] = gy; grad[k][2] = gz; }
  };
  set(0, SH_C0, 0, 0, 0);
  if (degree < 1) return;
  set(1, -SH_C1 * y, 0, -SH_C1, 0);
  set(2, SH_C1 * z, 0, 0, SH_C1);
  set(3, -SH_C1 * x, -SH_C1, 0, 0);
  if (degree < 2) return;
  const float xx = x * x, yy = y * y, zz = z * z;
  const float* c2 = SH_C2;
  set(4, c2[0] * x * y, c2[0] * y, c2[0] * x, 0);
  set(5, c2[1] * y * z, 0, c2[1] * z, c2[1] * y);
  set(6, c2[2] * (2 * zz - xx - yy), -2 * c2[2] * x, -2 * c2[2] * y, 4 * c2[2] * z);
  set(7, c2[3] * x * z, c2[3] * z, 0, c2[3] * x);
  set(8, c2[4] * (xx - yy), 2 * c2[4] * x, -2 * c2[4] * y, 0);
  if (degree < 3) return;
  const float* c3 = SH_C3;
  set(9, c3[0] * y * (3 * xx - yy), 6 * c3[0] * x * y, c3[0] * (3 * xx - 3 * yy), 0);
  set(10, c3[1] * x * y * z, c3[1] * y * z, c3[1] * x * z, c3[1] * x * y);
  set(11, c3[2] * y * (4 * zz - xx - yy), -2 * c3[2] * x * y, c3[2] * (4 * zz - xx - 3 * yy),
      8 * c3[2] * y * z);
  set(12, c3[3] * z * (2 * zz - 3 * xx - 3 * yy), -6 * c3[3] * x * z, -6 * c3[3] * y * z,
      c3[3] * (6 * zz - 3 * xx - 3 * yy));
  set(13, c3[4] * x * (4 * zz - xx - yy), c3[4] * (4 * zz - 3 * xx - yy), -2 * c3[4] * x * y,
      8 * c3[4] * x * z);
  set(14, c3[5] * z * (xx - yy), 2 * c3[5] * x * z, -2 * c3[5] * y * z, c3[5] * (xx - yy));
  set(15, c3[6] * x * (xx - 3 * yy), c3[6] * (3 * xx - 3 * yy), -6 * c3[6] * x * y, 0);
}

struct Camera {
  float R[3][3], t[3], centre[3], fx, fy, cx, cy, lox, hix, loy, hiy;
  Camera(const float* w2c, const float* K, int width, int height) {
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) R[i][j] = w2c[4 * i + j];
      t[i] = w2c[4 * i + 3];
    }
    for (int j = 0; j < 3; ++j)
      centre[j] = -(R[0][j] * t[0] + R[1][j] * t[1] + R[2][j] * t[2]);
    fx = K[0]; fy = K[4]; cx = K[2]; cy = K[5];
    const float tan_x = 0.5f * width / fx, tan_y = 0.5f * height / fy;
    const float ex = cx + 0.5f, ey = cy + 0.5f;
    lox = -(ex / fx + 0.3f * tan_x); hix = (width - ex) / fx + 0.3f * tan_x;
    loy = -(ey / fy + 0.3f * tan_y); hiy = (height - ey) / fy + 0.3f * tan_y;
  }
};

// f(j) for j in 0..n-1, blocks of 1024 handed to `threads` threads.
template <class F>
void for_each_gaussian(int64_t n, int threads, F&& f) {
  for_each_block(n, 1024, threads, [&](int64_t b, int64_t e) {
    for (int64_t j = b; j < e; ++j) f(j);
  });
}

// Unit direction dir[3] from the camera centre to the mean m; returns their distance.
float view_direction(const Camera& cam, const float* m, float* dir) {
  float v[3];
  for (int d = 0; d < 3; ++d) v[d] = m[d] - cam.centre[d];
  const float len = std::max(std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]), 1e-12f);
  for (int d = 0; d < 3; ++d) dir[d] = v[d] / len;
  return len;
}

// Channel ch of Gaussian i's SH colour before the + 0.5 and the clamp, bands 0..nb-1.
float sh_value(const float* basis, const float* sh_dc, const float* sh_rest, int64_t i,
               int n_rest, int nb, int ch) {
  float x = basis[0] * sh_dc[3 * i + ch];
  for (int k = 1; k < nb; ++k) x += basis[k] * sh_rest[(i * n_rest + k - 1) * 3 + ch];
  return x;
}

// Everything the forward of one Gaussian computes that its backward needs again.
struct Projection {
  float p[3], z, tx, ty, J[2][3], M[2][3], qn[4], qlen, Rq[3][3], s[3], A[3][3], S[3][3];
  float a, b, c, det, dir[3], vlen, raw[3];
  bool ok, clamp_x, clamp_y;
};

void project_one(const Camera& cam, const float* m, const float* ls, const float* q,
                 float eps2d, Projection& P) {
  for (int i = 0; i < 3; ++i)
    P.p[i] = cam.R[i][0] * m[0] + cam.R[i][1] * m[1] + cam.R[i][2] * m[2] + cam.t[i];
  P.z = std::max(P.p[2], 1e-6f);
  const float rx = P.p[0] / P.z, ry = P.p[1] / P.z;
  P.clamp_x = rx < cam.lox || rx > cam.hix;
  P.clamp_y = ry < cam.loy || ry > cam.hiy;
  P.tx = P.z * std::min(std::max(rx, cam.lox), cam.hix);
  P.ty = P.z * std::min(std::max(ry, cam.loy), cam.hiy);
  const float z2 = P.z * P.z;
  const float J[2][3] = {{cam.fx / P.z, 0.0f, -cam.fx * P.tx / z2},
                         {0.0f, cam.fy / P.z, -cam.fy * P.ty / z2}};
  for (int i = 0; i < 2; ++i)
    for (int j = 0; j < 3; ++j) {
      P.J[i][j] = J[i][j];
      P.M[i][j] = J[i][0] * cam.R[0][j] + J[i][1] * cam.R[1][j] + J[i][2] * cam.R[2][j];
    }
  P.qlen = std::max(std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]), 1e-12f);
  for (int i = 0; i < 4; ++i) P.qn[i] = q[i] / P.qlen;
  const float w = P.qn[0], x = P.qn[1], y = P.qn[2], zq = P.qn[3];
  const float R[3][3] = {{1 - 2 * (y * y + zq * zq), 2 * (x * y - w * zq), 2 * (x * zq + w * y)},
                         {2 * (x * y + w * zq), 1 - 2 * (x * x + zq * zq), 2 * (y * zq - w * x)},
                         {2 * (x * zq - w * y), 2 * (y * zq + w * x), 1 - 2 * (x * x + y * y)}};
  for (int j = 0; j < 3; ++j) P.s[j] = std::exp(ls[j]);
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) { P.Rq[i][j] = R[i][j]; P.A[i][j] = R[i][j] * P.s[j]; }
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      P.S[i][j] = P.A[i][0] * P.A[j][0] + P.A[i][1] * P.A[j][1] + P.A[i][2] * P.A[j][2];
  float MS[2][3];  // M Sigma
  for (int i = 0; i < 2; ++i)
    for (int j = 0; j < 3; ++j)
      MS[i][j] = P.M[i][0] * P.S[0][j] + P.M[i][1] * P.S[1][j] + P.M[i][2] * P.S[2][j];
  auto cov = [&](int i, int j) {
    return MS[i][0] * P.M[j][0] + MS[i][1] * P.M[j][1] + MS[i][2] * P.M[j][2];
  };
  P.a = cov(0, 0) + eps2d; P.b = cov(0, 1); P.c = cov(1, 1) + eps2d;
  const float det = P.a * P.c - P.b * P.b;
  P.ok = det > 1e-12f;
  P.det = P.ok ? det : 1.0f;
}


// ---- the forward projection, eight Gaussians at a time (the same arithmetic as project_one,
// sh_basis and sh_value, lane-wise; the backward pass recomputes with the scalar code) ----

inline vf vsqrt(vf x) {
#ifdef __AVX__
  __m256 m;
  std::memcpy(&m, &x, sizeof(m));
  m = _mm256_sqrt_ps(m);
  std::memcpy(&x, &m, sizeof(m));
  return x;
#else
  for (int l = 0; l < L; ++l) x[l] = std::sqrt(x[l]);
  return x;
#endif
}

// exp(x) for any float x: exp_small's reduction holds while 2^n is a normal float, so x is
// clamped to [-87, 88] (exp of a log-scale; beyond that the scalar expf is 0 or inf).
inline vf exp_any(vf x) { return exp_small(vmin(vmax(x, splat(-87.0f)), splat(88.0f))); }

inline vf select(vi mask, vf a, vf b) { return mask ? a : b; }

// Gaussians ids[j0 .. j0 + cnt) (cnt <= L), written to the outputs' rows j0 .. j0 + cnt.
void project_block(const Camera& cam, int64_t j0, int cnt, const int64_t* ids,
                   const float* means, const float* log_scales, const float* quats,
                   const float* sh_dc, const float* sh_rest, int n_rest, int degree, float eps2d,
                   float* means2d, float* conics, float* depths, float* colours, float* lam_max,
                   uint8_t* ok) {
  int64_t id[L];
  for (int l = 0; l < L; ++l) id[l] = ids[j0 + std::min(l, cnt - 1)];
  vf m[3], ls[3], q[4];
  for (int l = 0; l < L; ++l) {
    for (int d = 0; d < 3; ++d) {
      m[d][l] = means[3 * id[l] + d];
      ls[d][l] = log_scales[3 * id[l] + d];
    }
    for (int d = 0; d < 4; ++d) q[d][l] = quats[4 * id[l] + d];
  }
  vf p[3];
  for (int i = 0; i < 3; ++i)
    p[i] = cam.R[i][0] * m[0] + cam.R[i][1] * m[1] + cam.R[i][2] * m[2] + cam.t[i];
  const vf z = vmax(p[2], splat(1e-6f));
  const vf rx = p[0] / z, ry = p[1] / z;
  const vf tx = z * vmin(vmax(rx, splat(cam.lox)), splat(cam.hix));
  const vf ty = z * vmin(vmax(ry, splat(cam.loy)), splat(cam.hiy));
  const vf z2 = z * z;
  const vf J00 = cam.fx / z, J02 = -cam.fx * tx / z2, J11 = cam.fy / z, J12 = -cam.fy * ty / z2;
  vf M[2][3];
  for (int j = 0; j < 3; ++j) {
    M[0][j] = J00 * cam.R[0][j] + J02 * cam.R[2][j];
    M[1][j] = J11 * cam.R[1][j] + J12 * cam.R[2][j];
  }
  const vf qlen = vmax(vsqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]),
                       splat(1e-12f));
  const vf w = q[0] / qlen, x = q[1] / qlen, y = q[2] / qlen, zq = q[3] / qlen;
  const vf R[3][3] = {{1 - 2 * (y * y + zq * zq), 2 * (x * y - w * zq), 2 * (x * zq + w * y)},
                      {2 * (x * y + w * zq), 1 - 2 * (x * x + zq * zq), 2 * (y * zq - w * x)},
                      {2 * (x * zq - w * y), 2 * (y * zq + w * x), 1 - 2 * (x * x + y * y)}};
  vf A[3][3];
  for (int j = 0; j < 3; ++j) {
    const vf sj = exp_any(ls[j]);
    for (int i = 0; i < 3; ++i) A[i][j] = R[i][j] * sj;
  }
  vf S[3][3];
  for (int i = 0; i < 3; ++i)
    for (int j = i; j < 3; ++j)
      S[i][j] = S[j][i] = A[i][0] * A[j][0] + A[i][1] * A[j][1] + A[i][2] * A[j][2];
  vf MS[2][3];
  for (int i = 0; i < 2; ++i)
    for (int j = 0; j < 3; ++j)
      MS[i][j] = M[i][0] * S[0][j] + M[i][1] * S[1][j] + M[i][2] * S[2][j];
  const vf a = MS[0][0] * M[0][0] + MS[0][1] * M[0][1] + MS[0][2] * M[0][2] + eps2d;
  const vf b = MS[0][0] * M[1][0] + MS[0][1] * M[1][1] + MS[0][2] * M[1][2];
  const vf c = MS[1][0] * M[1][0] + MS[1][1] * M[1][1] + MS[1][2] * M[1][2] + eps2d;
  const vf det0 = a * c - b * b;
  const vi is_ok = det0 > 1e-12f;
  const vf det = select(is_ok, det0, splat(1.0f));
  const vf mid = 0.5f * (a + c);
  const vf lam = mid + vsqrt(vmax(mid * mid - det, splat(0.1f)));
  const vf u = cam.fx * p[0] / z + cam.cx, v = cam.fy * p[1] / z + cam.cy;
  vf dir[3];
  for (int d = 0; d < 3; ++d) dir[d] = m[d] - cam.centre[d];
  const vf len = vmax(vsqrt(dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]),
                      splat(1e-12f));
  for (auto& d : dir) d = d / len;
  // the SH basis of sh_basis, lane-wise
  vf basis[16];
  const vf dx = dir[0], dy = dir[1], dz = dir[2];
  basis[0] = splat(SH_C0);
  const int nb = std::min((degree + 1) * (degree + 1), n_rest + 1);
  if (nb > 1) {
    basis[1] = -SH_C1 * dy; basis[2] = SH_C1 * dz; basis[3] = -SH_C1 * dx;
  }
  if (nb > 4) {
    const vf xx = dx * dx, yy = dy * dy, zz = dz * dz;
    basis[4] = SH_C2[0] * dx * dy; basis[5] = SH_C2[1] * dy * dz;
    basis[6] = SH_C2[2] * (2 * zz - xx - yy); basis[7] = SH_C2[3] * dx * dz;
    basis[8] = SH_C2[4] * (xx - yy);
    if (nb > 9) {
      basis[9] = SH_C3[0] * dy * (3 * xx - yy); basis[10] = SH_C3[1] * dx * dy * dz;
      basis[11] = SH_C3[2] * dy * (4 * zz - xx - yy);
      basis[12] = SH_C3[3] * dz * (2 * zz - 3 * xx - 3 * yy);
      basis[13] = SH_C3[4] * dx * (4 * zz - xx - yy); basis[14] = SH_C3[5] * dz * (xx - yy);
      basis[15] = SH_C3[6] * dx * (xx - 3 * yy);
    }
  }
  vf col[3];
  for (int ch = 0; ch < 3; ++ch) {
    vf coef;
    for (int l = 0; l < L; ++l) coef[l] = sh_dc[3 * id[l] + ch];
    vf acc = basis[0] * coef;
    for (int k = 1; k < nb; ++k) {
      for (int l = 0; l < L; ++l) coef[l] = sh_rest[(id[l] * n_rest + k - 1) * 3 + ch];
      acc += basis[k] * coef;
    }
    col[ch] = vmax(acc + 0.5f, vf{});
  }
  for (int l = 0; l < cnt; ++l) {
    const int64_t j = j0 + l;
    conics[3 * j] = c[l] / det[l]; conics[3 * j + 1] = -b[l] / det[l];
    conics[3 * j + 2] = a[l] / det[l];
    lam_max[j] = lam[l];
    ok[j] = is_ok[l] != 0;
    means2d[2 * j] = u[l]; means2d[2 * j + 1] = v[l];
    depths[j] = p[2][l];
    for (int ch = 0; ch < 3; ++ch) colours[3 * j + ch] = col[ch][l];
  }
}

}  // namespace

extern "C" {

// Projection of the Gaussians `ids` [n] of a model (means [N, 3], log_scales [N, 3], quats
// [N, 4], sh_dc [N, 3], sh_rest [N, n_rest, 3]) into a camera (w2c [16], K [9] row-major):
// means2d [n, 2], conics [n, 3], depths [n], colours [n, 3] (SH bands up to `degree`,
// + 0.5, clamped at 0), lam_max [n], ok [n] (1 where the 2-D covariance is invertible).
void ugna_gs_project(int64_t n, const int64_t* ids, const float* means, const float* log_scales,
                     const float* quats, const float* sh_dc, const float* sh_rest, int n_rest,
                     int degree, const float* w2c, const float* K, int width, int height,
                     float eps2d, float* means2d, float* conics, float* depths, float* colours,
                     float* lam_max, uint8_t* ok, int threads) {
  const Camera cam(w2c, K, width, height);
  for_each_block(n, 1024, threads, [&](int64_t b, int64_t e) {
    for (int64_t j = b; j < e; j += L)
      project_block(cam, j, static_cast<int>(std::min<int64_t>(L, e - j)), ids, means,
                    log_scales, quats, sh_dc, sh_rest, n_rest, degree, eps2d, means2d, conics,
                    depths, colours, lam_max, ok);
  });
}

// Backward of `ugna_gs_project`: the gradients of means2d, conics, depths, colours [n, ...]
// into the model's g_means, g_log_scales, g_quats, g_sh_dc, g_sh_rest (full size, rows `ids`
// written, which are distinct; zeroed by the caller).
void ugna_gs_project_backward(int64_t n, const int64_t* ids, const float* means,
                              const float* log_scales, const float* quats, const float* sh_dc,
                              const float* sh_rest, int n_rest, int degree, const float* w2c,
                              const float* K, int width, int height, float eps2d,
                              const float* g_means2d, const float* g_conics,
                              const float* g_depths, const float* g_colours, float* g_means,
                              float* g_log_scales, float* g_quats, float* g_sh_dc,
                              float* g_sh_rest, int threads) {
  const Camera cam(w2c, K, width, height);
  for_each_gaussian(n, threads, [&](int64_t j) {
    const int64_t i = ids[j];
    Projection P;
    project_one(cam, means + 3 * i, log_scales + 3 * i, quats + 4 * i, eps2d, P);
    float dp[3] = {0, 0, g_depths[j]}, dz = 0.0f;
    // means2d = f p / z + c
    dp[0] += cam.fx / P.z * g_means2d[2 * j];
    dp[1] += cam.fy / P.z * g_means2d[2 * j + 1];
    dz -= (cam.fx * P.p[0] * g_means2d[2 * j] + cam.fy * P.p[1] * g_means2d[2 * j + 1])
          / (P.z * P.z);
    // conic = (c, -b, a) / det
    const float* dc = g_conics + 3 * j;
    float da, db, dcc;
    if (P.ok) {
      const float s = (P.c * dc[0] - P.b * dc[1] + P.a * dc[2]) / (P.det * P.det);
      da = dc[2] / P.det - s * P.c;
      db = -dc[1] / P.det + 2.0f * s * P.b;
      dcc = dc[0] / P.det - s * P.a;
    } else {
      da = dc[2]; db = -dc[1]; dcc = dc[0];
    }
    // cov2d = M Sigma M^T: G = dC + dC^T, dM = G M Sigma, dA = M^T G M A
    const float G[2][2] = {{2 * da, db}, {db, 2 * dcc}};
    float GM[2][3], dM[2][3], MtGM[3][3];
    for (int r = 0; r < 2; ++r)
      for (int q = 0; q < 3; ++q) GM[r][q] = G[r][0] * P.M[0][q] + G[r][1] * P.M[1][q];
    for (int r = 0; r < 2; ++r)
      for (int q = 0; q < 3; ++q)
        dM[r][q] = GM[r][0] * P.S[0][q] + GM[r][1] * P.S[1][q] + GM[r][2] * P.S[2][q];
    for (int r = 0; r < 3; ++r)
      for (int q = 0; q < 3; ++q) MtGM[r][q] = P.M[0][r] * GM[0][q] + P.M[1][r] * GM[1][q];
    float dA[3][3];
    for (int r = 0; r < 3; ++r)
      for (int q = 0; q < 3; ++q)
        dA[r][q] = MtGM[r][0] * P.A[0][q] + MtGM[r][1] * P.A[1][q] + MtGM[r][2] * P.A[2][q];
    // A = Rq diag(s)
    float dR[3][3];
    for (int q = 0; q < 3; ++q) {
      float ds = 0.0f;
      for (int r = 0; r < 3; ++r) { dR[r][q] = dA[r][q] * P.s[q]; ds += dA[r][q] * P.Rq[r][q]; }
      g_log_scales[3 * i + q] = ds * P.s[q];
    }
    const float w = P.qn[0], x = P.qn[1], y = P.qn[2], zq = P.qn[3];
    const float dqn[4] = {
        2 * (-zq * dR[0][1] + y * dR[0][2] + zq * dR[1][0] - x * dR[1][2] - y * dR[2][0]
             + x * dR[2][1]),
        2 * (y * dR[0][1] + zq * dR[0][2] + y * dR[1][0] - 2 * x * dR[1][1] - w * dR[1][2]
             + zq * dR[2][0] + w * dR[2][1] - 2 * x * dR[2][2]),
        2 * (-2 * y * dR[0][0] + x * dR[0][1] + w * dR[0][2] + x * dR[1][0] + zq * dR[1][2]
             - w * dR[2][0] + zq * dR[2][1] - 2 * y * dR[2][2]),
        2 * (-2 * zq * dR[0][0] - w * dR[0][1] + x * dR[0][2] + w * dR[1][0]
             - 2 * zq * dR[1][1] + y * dR[1][2] + x * dR[2][0] + y * dR[2][1])};
    const float qdot = P.qn[0] * dqn[0] + P.qn[1] * dqn[1] + P.qn[2] * dqn[2] + P.qn[3] * dqn[3];
    for (int r = 0; r < 4; ++r) g_quats[4 * i + r] = (dqn[r] - P.qn[r] * qdot) / P.qlen;
    // M = J R (R the camera's): dJ = dM R^T
    float dJ[2][3];
    for (int r = 0; r < 2; ++r)
      for (int q = 0; q < 3; ++q)
        dJ[r][q] = dM[r][0] * cam.R[q][0] + dM[r][1] * cam.R[q][1] + dM[r][2] * cam.R[q][2];
    const float z2 = P.z * P.z, z3 = z2 * P.z;
    dz += -cam.fx / z2 * dJ[0][0] + 2 * cam.fx * P.tx / z3 * dJ[0][2]
          - cam.fy / z2 * dJ[1][1] + 2 * cam.fy * P.ty / z3 * dJ[1][2];
    const float dtx = -cam.fx / z2 * dJ[0][2], dty = -cam.fy / z2 * dJ[1][2];
    if (P.clamp_x) dz += dtx * P.tx / P.z; else dp[0] += dtx;
    if (P.clamp_y) dz += dty * P.ty / P.z; else dp[1] += dty;
    if (P.p[2] >= 1e-6f) dp[2] += dz;
    // colours: SH at dir = normalize(mean - camera centre), + 0.5, clamped at 0
    float dir[3], basis[16], dbasis[16][3];
    const float len = view_direction(cam, means + 3 * i, dir);
    sh_basis(degree, dir[0], dir[1], dir[2], basis, dbasis);
    const int Kb = std::min((degree + 1) * (degree + 1), n_rest + 1);
    float ddir[3] = {0, 0, 0};
    for (int ch = 0; ch < 3; ++ch) {
      const float x0 = sh_value(basis, sh_dc, sh_rest, i, n_rest, Kb, ch);
      const float g = x0 + 0.5f >= 0.0f ? g_colours[3 * j + ch] : 0.0f;
      g_sh_dc[3 * i + ch] = basis[0] * g;
      for (int k = 1; k < Kb; ++k) {
        g_sh_rest[(i * n_rest + k - 1) * 3 + ch] = basis[k] * g;
        const float coef = sh_rest[(i * n_rest + k - 1) * 3 + ch] * g;
        for (int d = 0; d < 3; ++d) ddir[d] += dbasis[k][d] * coef;
      }
    }
    const float dd = dir[0] * ddir[0] + dir[1] * ddir[1] + dir[2] * ddir[2];
    for (int d = 0; d < 3; ++d) {
      const float dv = (ddir[d] - dir[d] * dd) / len;
      g_means[3 * i + d] = cam.R[0][d] * dp[0] + cam.R[1][d] * dp[1] + cam.R[2][d] * dp[2] + dv;
    }
  });
}

}  // extern "C"
