#include "model/normal_rng.h"

#include <cstdint>
#include <cstring>
#include <random>
#include <vector>

#include "gtest/gtest.h"

namespace mdf {
namespace {

// Masks of several shapes: none kept, all kept, alternating (every cos or
// every sin half skipped), random; odd lengths so a Box-Muller pair
// straddles two blocks.
std::vector<std::vector<uint8_t>> Masks(size_t n) {
  std::vector<std::vector<uint8_t>> masks;
  masks.emplace_back(n, 0);
  masks.emplace_back(n, 1);
  for (int phase : {0, 1}) {
    std::vector<uint8_t> m(n);
    for (size_t i = 0; i < n; ++i) m[i] = (i + phase) % 2;
    masks.push_back(m);
  }
  std::mt19937 gen(5);
  for (int r = 0; r < 6; ++r) {
    std::vector<uint8_t> m(n);
    for (auto& v : m) v = gen() % 4 == 0;  // Sparse, like target dims.
    masks.push_back(m);
  }
  return masks;
}

TEST(NormalRngTest, FillWhereEqualsFillAtKeptEntriesBitForBit) {
  for (size_t n : {1u, 7u, 64u, 157u}) {
    for (const auto& mask : Masks(n)) {
      NormalRng full(123), masked(123);
      std::vector<float> a(n), b(n, -7.0f);
      // Three blocks in a row, so the spare carries across calls.
      for (int block = 0; block < 3; ++block) {
        full.Fill(a);
        std::fill(b.begin(), b.end(), -7.0f);
        masked.FillWhere(b, mask);
        for (size_t i = 0; i < n; ++i) {
          if (mask[i]) {
            EXPECT_EQ(std::memcmp(&a[i], &b[i], sizeof(float)), 0)
                << "n " << n << " block " << block << " i " << i;
          } else {
            EXPECT_EQ(b[i], -7.0f) << "skipped entry was written";
          }
        }
      }
    }
  }
}

TEST(NormalRngTest, FillWhereLeavesTheGeneratorWhereFillDoes) {
  for (size_t n : {1u, 6u, 157u}) {
    for (const auto& mask : Masks(n)) {
      NormalRng full(9), masked(9);
      std::vector<float> a(n), b(n);
      full.Fill(a);
      masked.FillWhere(b, mask);
      for (int i = 0; i < 11; ++i) {
        const float x = full.Next(), y = masked.Next();
        EXPECT_EQ(std::memcmp(&x, &y, sizeof(float)), 0) << n << " " << i;
      }
    }
  }
}

TEST(NormalRngTest, DrawsLookStandardNormal) {
  NormalRng rng(1);
  std::vector<float> v(200000);
  rng.Fill(v);
  double sum = 0, sq = 0;
  for (float x : v) {
    sum += x;
    sq += double(x) * x;
  }
  const double mean = sum / v.size(), var = sq / v.size() - mean * mean;
  EXPECT_NEAR(mean, 0.0, 0.01);
  EXPECT_NEAR(var, 1.0, 0.01);
}

}  // namespace
}  // namespace mdf
