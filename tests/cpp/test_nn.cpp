// The inference engine: JSON header parser, weight-file checks, fast kernels against their
// naive references, and the predictor's fast path against its reference path.
#include <doctest/doctest.h>

#include "keypose/crc32.hpp"
#include "keypose/nn.hpp"

#include <cmath>
#include <cstring>
#include <random>
#include <sstream>
#include <string>
#include <vector>

using namespace keypose::nn;

namespace {

std::vector<float> random_floats(std::size_t n, std::uint32_t seed, float scale = 1.0f) {
  std::mt19937 rng(seed);
  std::normal_distribution<float> dist(0.0f, scale);
  std::vector<float> v(n);
  for (float& x : v) x = dist(rng);
  return v;
}

double max_abs_diff(const float* a, const float* b, std::size_t n) {
  double m = 0.0;
  for (std::size_t i = 0; i < n; ++i) m = std::max(m, std::fabs(static_cast<double>(a[i]) - b[i]));
  return m;
}

std::string le32(std::uint32_t v) {
  std::string s(4, '\0');
  for (int i = 0; i < 4; ++i) s[i] = static_cast<char>((v >> (8 * i)) & 0xFF);
  return s;
}
std::uint64_t read_le64(const char* p) {
  std::uint64_t v = 0;
  for (int i = 7; i >= 0; --i) v = (v << 8) | static_cast<unsigned char>(p[i]);
  return v;
}
std::string le64(std::uint64_t v) {
  std::string s(8, '\0');
  for (int i = 0; i < 8; ++i) s[i] = static_cast<char>((v >> (8 * i)) & 0xFF);
  return s;
}

// Bytes of a weight file holding the given tensors (a test-side encoder of the documented
// layout; the package's writer is keypose.predictor.export, tested against this reader in
// pytest).
std::string weight_bytes(const std::string& extra_header,
                         const std::vector<std::pair<std::string, Tensor>>& tensors,
                         std::uint32_t version = 1) {
  std::string data;
  std::ostringstream table;
  table << "[";
  for (std::size_t i = 0; i < tensors.size(); ++i) {
    while (data.size() % 64) data.push_back('\0');
    const Tensor& t = tensors[i].second;
    table << (i ? "," : "") << "{\"name\":\"" << tensors[i].first << "\",\"dtype\":\"float32\",\"shape\":[";
    for (int d = 0; d < t.rank(); ++d) table << (d ? "," : "") << t.dim(d);
    table << "],\"offset\":" << data.size() << ",\"nbytes\":" << t.numel() * 4 << "}";
    data.append(reinterpret_cast<const char*>(t.data()), static_cast<std::size_t>(t.numel()) * 4);
  }
  table << "]";
  std::ostringstream header;
  header << "{\"format\":\"keypose-weights\"," << extra_header << "\"tensors\":" << table.str()
         << ",\"data_bytes\":" << data.size()
         << ",\"data_crc32\":" << keypose::crc32(data.data(), data.size()) << "}";
  const std::string h = header.str();
  std::string bytes(kWeightMagic, 8);
  bytes +=
      le32(version) + le64(h.size()) + (version >= 2 ? le32(keypose::crc32(h.data(), h.size())) : "") + h;
  while (bytes.size() % 64) bytes.push_back('\0');
  return bytes + data;
}

struct TinyArch {
  int obs = 23, kp = 11, embed = 32, hidden = 48, blocks = 2, fourier = 16, stages = 4;
};

std::string predictor_header(const TinyArch& a) {
  std::ostringstream h;
  auto stats = [](int n, double lo, double hi) {
    std::ostringstream s;
    s << "{\"low\":[";
    for (int i = 0; i < n; ++i) s << (i ? "," : "") << lo - 0.01 * i;
    s << "],\"high\":[";
    for (int i = 0; i < n; ++i)
      s << (i ? "," : "") << (i == 3 ? lo - 0.01 * i : hi + 0.02 * i);  // one guarded channel
    s << "],\"min_range\":1e-6}";
    return s.str();
  };
  h << "\"model\":\"keypose-consistency-predictor\",\"architecture\":{\"obs_dim\":" << a.obs
    << ",\"keypose_dim\":" << a.kp << ",\"embed_dim\":" << a.embed << ",\"hidden_dim\":" << a.hidden
    << ",\"num_blocks\":" << a.blocks << ",\"fourier_dim\":" << a.fourier
    << ",\"fourier_max_freq\":100.0,\"num_stages\":" << a.stages
    << ",\"activation\":\"silu\",\"layer_norm_eps\":1e-5},"
    << "\"consistency\":{\"sigma_min\":0.002,\"sigma_max\":80.0,\"sigma_data\":0.5,\"noise_embed_scale\":0."
       "25,"
    << "\"confidence_sigma\":0.2},\"normaliser\":{\"observation\":" << stats(a.obs, -0.5, 0.7)
    << ",\"keypose\":" << stats(a.kp, -0.2, 1.1) << "},";
  return h.str();
}

std::vector<std::pair<std::string, Tensor>> predictor_tensors(const TinyArch& a, std::uint32_t seed) {
  std::vector<std::pair<std::string, Tensor>> t;
  std::uint32_t s = seed;
  auto linear = [&](const std::string& name, int in, int out) {
    const float scale = 1.0f / std::sqrt(static_cast<float>(in));
    t.emplace_back(name + ".weight",
                   Tensor({out, in}, random_floats(static_cast<std::size_t>(out) * in, ++s, scale).data()));
    t.emplace_back(name + ".bias",
                   Tensor({out}, random_floats(static_cast<std::size_t>(out), ++s, 0.1f).data()));
  };
  linear("obs_encoder.0", a.obs, a.embed);
  linear("obs_encoder.2", a.embed, a.embed);
  linear("noise_mlp.0", a.fourier, a.embed);
  linear("noise_mlp.2", a.embed, a.embed);
  linear("stage_head.0", a.embed, a.embed);
  linear("stage_head.2", a.embed, a.stages);
  linear("in_proj", a.kp, a.hidden);
  for (int b = 0; b < a.blocks; ++b) {
    linear("blocks." + std::to_string(b) + ".film", a.embed, 2 * a.hidden);
    linear("blocks." + std::to_string(b) + ".linear", a.hidden, a.hidden);
  }
  linear("out_proj", a.hidden, a.kp);
  return t;
}

std::vector<double> random_obs(int batch, int dim, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(-0.6, 0.8);
  std::vector<double> obs(static_cast<std::size_t>(batch) * dim);
  for (double& x : obs) x = u(rng);
  return obs;
}

}  // namespace

TEST_SUITE("nn") {
  TEST_CASE("json: values, escapes, nesting and paths in errors") {
    const Json j =
        Json::parse(R"({"a": [1, 2.5e1, -3], "b": {"c": "x\"y\u00e9\n"}, "t": true, "n": null})", "doc");
    CHECK(j.at("a").as_ints() == std::vector<std::int64_t>{1, 25, -3});
    CHECK(j.at("b").at("c").as_string() == "x\"y\xC3\xA9\n");
    CHECK(j.at("t").as_bool());
    CHECK(j.at("n").is_null());
    CHECK(j.number_or("missing", 7.0) == 7.0);
    try {
      (void)j.at("b").at("c").as_int();
      FAIL("expected an error");
    } catch (const std::runtime_error& e) {
      CHECK(std::string(e.what()) == "doc.b.c: expected a number, got a string");
    }
    CHECK_THROWS_WITH_AS((void)j.at("b").at("zz"), "doc.b: missing 'zz'", std::runtime_error);
    CHECK_THROWS_AS(Json::parse("{\"a\": 1,}"), std::runtime_error);
    CHECK_THROWS_AS(Json::parse("{\"a\": 1} x"), std::runtime_error);
    CHECK_THROWS_AS(Json::parse("{\"a\": 1, \"a\": 2}"), std::runtime_error);
    CHECK_THROWS_AS(Json::parse("[1.5"), std::runtime_error);
    CHECK_THROWS_AS(Json::parse(std::string(100, '[')), std::runtime_error);
    CHECK_THROWS_AS((void)Json::parse("2.5").as_int(), std::runtime_error);
    // Errors say where: the byte of a syntax error, the path of a duplicate, the depth limit.
    CHECK_THROWS_WITH(Json::parse("{\"a\": 1,}", "h"), doctest::Contains("h: invalid JSON: at byte 9: "));
    CHECK_THROWS_WITH(Json::parse(R"({"x": {"a": 1, "a": 2}})", "h"),
                      "h: invalid JSON: h.x: duplicate member 'a'");
    const std::string deep = std::string(65, '[') + std::string(65, ']');
    CHECK_THROWS_WITH(Json::parse(deep), doctest::Contains("nesting deeper than 64 levels"));
    CHECK(Json::parse(std::string(64, '[') + std::string(64, ']')).is_array());
    // Members keep file order; element paths are indexed.
    const Json order = Json::parse(R"({"z": 1, "a": [[0], {"k": 2}]})", "o");
    CHECK(order.as_object().front().first == "z");
    CHECK(order.at("a").at(1).at("k").path() == "o.a[1].k");
    CHECK(Json::parse("123456789012").as_int() == 123456789012LL);
  }

  TEST_CASE("tensor sizes: negative and overflowing shapes are refused") {
    CHECK(shape_numel({2, 3, 4}) == 24);
    CHECK(shape_numel({0, 1LL << 62}) == 0);
    CHECK_THROWS_WITH(shape_numel({2, -1}), doctest::Contains("negative extent"));
    CHECK_THROWS_WITH(shape_numel({1LL << 32, 1LL << 32}), doctest::Contains("too large"));
  }

  TEST_CASE("crc32: the IEEE check value, in one call and continued") {
    const std::string s = "123456789";
    CHECK(keypose::crc32(s.data(), s.size()) == 0xCBF43926u);
    CHECK(keypose::crc32(s.data() + 4, 5, keypose::crc32(s.data(), 4)) == 0xCBF43926u);
    CHECK(keypose::crc32(s.data(), 0, 7u) == 7u);
  }

  TEST_CASE("weight file: round trip and every check") {
    const Tensor a({2, 3}, random_floats(6, 1).data());
    const Tensor b({5}, random_floats(5, 2).data());
    const std::string good = weight_bytes("\"model\":\"test\",", {{"a", a}, {"b", b}});
    const WeightFile f = parse_weight_bytes(good, "good.bin");
    CHECK(f.names == std::vector<std::string>{"a", "b"});
    CHECK(f.tensors.at("a").shape() == Shape{2, 3});
    CHECK(max_abs_diff(f.tensors.at("b").data(), b.data(), 5) == 0.0);

    auto error_of = [](const std::string& bytes) {
      try {
        (void)parse_weight_bytes(bytes, "w.bin");
      } catch (const WeightFileError& e) {
        return std::string(e.what());
      }
      return std::string("no error");
    };
    std::string bad = good;
    bad[0] = 'X';
    CHECK(error_of(bad).find("wrong magic") != std::string::npos);
    CHECK(error_of(weight_bytes("", {{"a", a}}, 3)).find("version 3") != std::string::npos);
    // Version 2: the header carries a checksum, so an edit that keeps its length is caught.
    const std::string v2 = weight_bytes("", {{"a", a}}, 2);
    CHECK_NOTHROW(parse_weight_bytes(v2, "v2"));
    std::string edited_v2 = v2;
    edited_v2[edited_v2.find("float32") + 5] = '6';  // "float62"
    CHECK(error_of(edited_v2).find("header is corrupt or was edited") != std::string::npos);
    // The zeros between the header and the 64-byte aligned data are checked too (no checksum
    // covers them).
    const std::uint64_t header_end = 24 + read_le64(v2.data() + 12);
    REQUIRE(header_end % 64 != 0);
    std::string padded = v2;
    padded[header_end] = '\x01';
    CHECK(error_of(padded).find("non-zero padding byte at offset " + std::to_string(header_end)) !=
          std::string::npos);
    CHECK(error_of(good.substr(0, good.size() - 4)).find("truncated") != std::string::npos);
    CHECK(error_of(good + "junk").find("size mismatch") != std::string::npos);
    CHECK(error_of(good.substr(0, 30)).find("truncated") != std::string::npos);
    bad = good;
    bad[bad.size() - 1] ^= 0x55;
    CHECK(error_of(bad).find("checksum") != std::string::npos);
    CHECK(error_of("").find("wrong magic") != std::string::npos);
    CHECK(error_of("KPWEIGHT" + le32(1) + le64(1ull << 40)).find("header of") != std::string::npos);
    CHECK(error_of(std::string("KPWEIGHT") + le32(1) + le64(3) + "{x}").find("invalid JSON") !=
          std::string::npos);
    CHECK(error_of(weight_bytes("\"format\":\"other\",", {})).find("duplicate") != std::string::npos);
    // The per-tensor entries, each edited in place (same length, so the layout stays valid).
    auto edited = [&good](const std::string& from, const std::string& to) {
      REQUIRE(from.size() == to.size());
      std::string bytes = good;
      const std::size_t at = bytes.find(from);
      REQUIRE(at != std::string::npos);
      return bytes.replace(at, from.size(), to);
    };
    CHECK(error_of(edited("\"dtype\":\"float32\"", "\"dtype\":\"float64\"")).find("only float32") !=
          std::string::npos);
    CHECK(error_of(edited("\"nbytes\":24", "\"nbytes\":28")).find("28 bytes for shape (2, 3)") !=
          std::string::npos);
    CHECK(error_of(edited("\"offset\":64", "\"offset\":96")).find("lies outside the data section") !=
          std::string::npos);
    CHECK(error_of(edited("\"name\":\"b\"", "\"name\":\"a\"")).find("appears twice") != std::string::npos);
    CHECK_THROWS_AS((void)read_weight_file("/nonexistent/w.bin"), WeightFileError);

    WeightRegistry registry(f);
    CHECK_THROWS_WITH_AS((void)registry.get("a", {3, 2}),
                         "good.bin: tensor 'a' has shape (2, 3), the architecture in the header needs (3, 2)",
                         WeightFileError);
    CHECK_THROWS_AS((void)registry.get("c", {1}), WeightFileError);
    (void)registry.get("a", {2, 3});
    CHECK_THROWS_WITH_AS(registry.require_all_used(),
                         "good.bin: tensors not used by the architecture in the header: b", WeightFileError);
  }

  TEST_CASE("linear: fast kernel against the naive reference, all tile shapes") {
    for (int M : {1, 5, 6, 7, 24, 25}) {
      for (int K : {1, 11, 64, 100}) {
        for (int N : {1, 11, 16, 48, 64, 65, 130, 256}) {
          const auto x = random_floats(static_cast<std::size_t>(M) * (K + 3), 10 + M);
          const auto w = random_floats(static_cast<std::size_t>(N) * K, 20 + N, 0.3f);
          const auto b = random_floats(static_cast<std::size_t>(N), 30 + K);
          const int ldx = K + 3, ldy = N + 5;  // strided rows
          std::vector<float> y_ref(static_cast<std::size_t>(M) * ldy, 7.0f), y(y_ref);
          kernels::linear_ref(x.data(), ldx, w.data(), b.data(), y_ref.data(), ldy, M, K, N);
          const auto p = kernels::pack_linear(w.data(), b.data(), N, K);
          kernels::linear(x.data(), ldx, p, y.data(), ldy, M);
          CHECK(max_abs_diff(y.data(), y_ref.data(), y.size()) < 1e-5 * std::sqrt(static_cast<double>(K)));
          // Padding columns of y (beyond N) are left alone.
          for (int m = 0; m < M; ++m) CHECK(y[static_cast<std::size_t>(m) * ldy + N] == 7.0f);
          std::vector<float> acc(y_ref.size(), 1.5f);
          kernels::linear_accumulate(x.data(), ldx, p, acc.data(), ldy, M);
          for (int m = 0; m < M; ++m) {
            for (int n = 0; n < N; ++n) {
              const std::size_t i = static_cast<std::size_t>(m) * ldy + n;
              CHECK(std::fabs(acc[i] - (y_ref[i] + 1.5f)) < 1e-5 * std::sqrt(static_cast<double>(K)) + 1e-6);
            }
          }
        }
      }
    }
  }

  TEST_CASE("linear: the register tile of every instruction set this CPU runs") {
    const std::vector<std::string> levels = kernels::supported_simd_levels();
    REQUIRE(!levels.empty());
    CHECK(levels.front() == kernels::simd_level());
    for (const std::string& level : levels) {
      for (int M : {1, 4, 6, 10, 13, 20}) {
        for (int N : {1, 8, 12, 16, 24, 40, 64, 100, 384}) {
          const int K = 37;
          INFO(level, " M ", M, " N ", N);
          const auto x = random_floats(static_cast<std::size_t>(M) * K, 40 + M);
          const auto w = random_floats(static_cast<std::size_t>(N) * K, 50 + N, 0.3f);
          const auto b = random_floats(static_cast<std::size_t>(N), 60);
          std::vector<float> y_ref(static_cast<std::size_t>(M) * N), y(y_ref.size(), 2.0f);
          kernels::linear_ref(x.data(), K, w.data(), b.data(), y_ref.data(), N, M, K, N);
          const auto p = kernels::pack_linear(w.data(), b.data(), N, K);
          kernels::kernels_at_level(level).linear(x.data(), K, p.wt.data(), p.bias.data(), y.data(), N, M, K,
                                                  N, true);
          for (float& v : y) v -= 2.0f;
          CHECK(max_abs_diff(y.data(), y_ref.data(), y.size()) < 1e-5 * std::sqrt(static_cast<double>(K)));
        }
      }
    }
    CHECK_THROWS_AS(kernels::kernels_at_level("sve"), std::invalid_argument);
  }

  TEST_CASE("layer norm and attention: fast kernels of every level against the references") {
    for (int N : {4, 16, 37, 128}) {
      const int M = 7;
      const auto x = random_floats(static_cast<std::size_t>(M) * N, 70 + N, 3.0f);
      const auto g = random_floats(static_cast<std::size_t>(N), 71);
      const auto b = random_floats(static_cast<std::size_t>(N), 72);
      std::vector<float> ref(x.size()), fast(x.size());
      kernels::layer_norm_ref(x.data(), N, g.data(), b.data(), ref.data(), N, M, N, 1e-5f);
      kernels::layer_norm(x.data(), N, g.data(), b.data(), fast.data(), N, M, N, 1e-5f);
      CHECK(max_abs_diff(ref.data(), fast.data(), ref.size()) < 1e-5);
      for (const std::string& level : kernels::supported_simd_levels()) {
        INFO(level, " N ", N);
        std::fill(fast.begin(), fast.end(), 0.0f);
        kernels::kernels_at_level(level).layer_norm(x.data(), N, g.data(), b.data(), fast.data(), N, M, N,
                                                    1e-5f);
        CHECK(max_abs_diff(ref.data(), fast.data(), ref.size()) < 1e-5);
        kernels::kernels_at_level(level).layer_norm(x.data(), N, nullptr, nullptr, fast.data(), N, M, N,
                                                    1e-5f);
        kernels::layer_norm_ref(x.data(), N, nullptr, nullptr, ref.data(), N, M, N, 1e-5f);
        CHECK(max_abs_diff(ref.data(), fast.data(), ref.size()) < 1e-5);
        kernels::layer_norm_ref(x.data(), N, g.data(), b.data(), ref.data(), N, M, N, 1e-5f);
      }
    }
    // Independent check of the reference: one head, two keys, the causal mask by hand.
    {
      const float q[2] = {1.0f, 2.0f}, k[2] = {0.5f, -1.0f}, v[2] = {3.0f, 7.0f};
      const int limit[2] = {1, 2};
      float out[2];
      kernels::attention_ref(q, 1, k, 1, v, 1, out, 1, 2, 2, 1, 1, limit);
      CHECK(out[0] == doctest::Approx(3.0));  // query 0 sees key 0 only
      const double w0 = std::exp(2.0 * 0.5), w1 = std::exp(2.0 * -1.0);
      CHECK(out[1] == doctest::Approx((3.0 * w0 + 7.0 * w1) / (w0 + w1)));
    }
    for (int heads : {1, 4}) {
      for (int dh : {3, 8, 24, 32}) {
        const int Tq = 10, Tk = 3, E = heads * dh;
        const auto q = random_floats(static_cast<std::size_t>(Tq) * (E + 5), 80, 2.0f);
        const auto kv = random_floats(static_cast<std::size_t>(Tk) * 2 * E, 81, 2.0f);
        std::vector<int> limit(Tq);
        for (int i = 0; i < Tq; ++i) limit[i] = std::min(i + 2, Tk);
        for (const int* lim : {static_cast<const int*>(nullptr), static_cast<const int*>(limit.data())}) {
          std::vector<float> ref(static_cast<std::size_t>(Tq) * E), fast(ref.size());
          kernels::attention_ref(q.data(), E + 5, kv.data(), 2 * E, kv.data() + E, 2 * E, ref.data(), E, Tq,
                                 Tk, heads, dh, lim);
          kernels::attention(q.data(), E + 5, kv.data(), 2 * E, kv.data() + E, 2 * E, fast.data(), E, Tq, Tk,
                             heads, dh, lim);
          CHECK(max_abs_diff(ref.data(), fast.data(), ref.size()) < 2e-6);
          for (const std::string& level : kernels::supported_simd_levels()) {
            INFO(level, " heads ", heads, " head_dim ", dh);
            std::fill(fast.begin(), fast.end(), 0.0f);
            kernels::kernels_at_level(level).attention(q.data(), E + 5, kv.data(), 2 * E, kv.data() + E,
                                                       2 * E, fast.data(), E, Tq, Tk, heads, dh, lim);
            CHECK(max_abs_diff(ref.data(), fast.data(), ref.size()) < 2e-6);
          }
        }
      }
    }
    std::vector<float> z(8);
    const int bad[1] = {3};
    CHECK_THROWS_AS(kernels::attention(z.data(), 1, z.data(), 1, z.data(), 1, z.data(), 1, 1, 2, 1, 1, bad),
                    std::invalid_argument);
  }

  TEST_CASE("noise schedule: squared-cosine values, timesteps, a DDIM step by hand, errors") {
    NoiseSchedule s;
    s.compute();
    REQUIRE(s.alphas_cumprod.size() == 100);
    // alpha_bar_t = prod (1 - beta_i), beta_i = 1 - f((i + 1) / T) / f(i / T): the product
    // telescopes to f((t + 1) / T) / f(0) (before the 0.999 cap, which is not reached here).
    auto f = [](double t) { return std::pow(std::cos((t + 0.008) / 1.008 * 3.14159265358979323846 / 2), 2); };
    for (int t : {0, 10, 50, 98})
      CHECK(s.alphas_cumprod[t] == doctest::Approx(f((t + 1) / 100.0) / f(0)).epsilon(1e-5));
    CHECK(s.timesteps(10) == std::vector<int>{90, 80, 70, 60, 50, 40, 30, 20, 10, 0});
    CHECK(s.timesteps(100).front() == 99);
    CHECK_THROWS_AS(s.timesteps(0), std::invalid_argument);
    CHECK_THROWS_AS(s.timesteps(101), std::invalid_argument);
    // DDIM, eta 0: x_prev = sqrt(a_prev) x0 + sqrt(1 - a_prev) eps, x0 = (x - sqrt(1 - a) eps) / sqrt(a).
    const float eps = 0.3f, x = 0.2f;
    float out = 0.0f;
    s.step(Sampler::DDIM, &eps, 50, 40, &x, nullptr, &out, 1);
    const double a = s.alphas_cumprod[50], ap = s.alphas_cumprod[40];
    const double x0 = (0.2 - std::sqrt(1 - a) * 0.3) / std::sqrt(a);
    CHECK(out == doctest::Approx(std::sqrt(ap) * x0 + std::sqrt(1 - ap) * 0.3).epsilon(1e-6));
    CHECK_THROWS_AS(s.step(Sampler::DDPM, &eps, 50, 49, &x, nullptr, &out, 1), std::invalid_argument);
    CHECK_THROWS_AS(s.step(Sampler::DDIM, &eps, 50, 60, &x, nullptr, &out, 1), std::invalid_argument);
    NoiseSchedule bad;
    bad.beta_schedule = "sigmoid";
    CHECK_THROWS_AS(bad.compute(), std::invalid_argument);
    CHECK(sampler_from_name("ddpm") == Sampler::DDPM);
    CHECK_THROWS_AS(sampler_from_name("euler"), std::invalid_argument);
  }

  TEST_CASE("activations: fast kernels of every level against double-precision references") {
    std::vector<float> x;
    for (int i = -4000; i <= 4000; ++i) x.push_back(static_cast<float>(i) * 0.025f);  // [-100, 100]
    for (float v : {-1e30f, -90.0f, 90.0f, 1e30f}) x.push_back(v);
    for (auto a : {kernels::Activation::SiLU, kernels::Activation::Mish, kernels::Activation::GELU,
                   kernels::Activation::ReLU}) {
      std::vector<float> ref = x;
      kernels::activate_ref(a, ref.data(), static_cast<std::int64_t>(ref.size()));
      std::vector<std::string> levels = kernels::supported_simd_levels();
      levels.push_back("dispatched");
      for (const std::string& level : levels) {
        // Odd lengths leave a scalar tail after the vector body of every width.
        for (std::int64_t n : {static_cast<std::int64_t>(x.size()), std::int64_t{13}}) {
          std::vector<float> fast = x;
          if (level == "dispatched") {
            kernels::activate(a, fast.data(), n);
          } else {
            kernels::kernels_at_level(level).activate(a, fast.data(), n);
          }
          for (std::int64_t i = 0; i < n; ++i) {
            INFO(level, " ", kernels::activation_name(a), " at x = ", x[i]);
            REQUIRE(std::isfinite(fast[i]));
            // GELU's fast erf is within 1.5e-7, scaled by up to |x| / 2 where erf is not saturated.
            const double tol = a == kernels::Activation::GELU ? 4e-7 : 2e-7;
            CHECK(std::fabs(fast[i] - ref[i]) <= tol * std::max(1.0f, std::fabs(ref[i])));
          }
          for (std::size_t i = static_cast<std::size_t>(n); i < x.size(); ++i) REQUIRE(fast[i] == x[i]);
        }
      }
    }
    CHECK(kernels::activation_from_name("mish") == kernels::Activation::Mish);
    CHECK_THROWS_AS(kernels::activation_from_name("tanh"), std::invalid_argument);
  }

  TEST_CASE("film_norm_act: fused kernel against layer norm + modulation + activation") {
    for (int N : {16, 48, 50, 256}) {
      const int M = 9;
      const auto x = random_floats(static_cast<std::size_t>(M) * N, 40 + N, 3.0f);
      auto scale1 = random_floats(static_cast<std::size_t>(N), 50 + N);
      const auto shift = random_floats(static_cast<std::size_t>(N), 60 + N);
      std::vector<float> y(x.size()), y_ref(x.size());
      kernels::film_norm_act(x.data(), N, scale1.data(), shift.data(), y.data(), N, M, N, 1e-5f,
                             kernels::Activation::SiLU);
      kernels::film_norm_act_ref(x.data(), N, scale1.data(), shift.data(), y_ref.data(), N, M, N, 1e-5f,
                                 kernels::Activation::SiLU);
      CHECK(max_abs_diff(y.data(), y_ref.data(), y.size()) < 2e-6);
      for (const std::string& level : kernels::supported_simd_levels()) {
        INFO(level, " N ", N);
        std::fill(y.begin(), y.end(), 0.0f);
        kernels::kernels_at_level(level).film_norm_act(x.data(), N, scale1.data(), shift.data(), y.data(), N,
                                                       M, N, 1e-5f, kernels::Activation::SiLU);
        CHECK(max_abs_diff(y.data(), y_ref.data(), y.size()) < 2e-6);
      }
      // With unit scale and zero shift the reference equals plain layer norm then the activation.
      std::fill(scale1.begin(), scale1.end(), 1.0f);
      std::vector<float> zeros(static_cast<std::size_t>(N), 0.0f), ln(x.size());
      kernels::film_norm_act_ref(x.data(), N, scale1.data(), zeros.data(), y_ref.data(), N, M, N, 1e-5f,
                                 kernels::Activation::Identity);
      kernels::layer_norm_ref(x.data(), N, nullptr, nullptr, ln.data(), N, M, N, 1e-5f);
      CHECK(max_abs_diff(ln.data(), y_ref.data(), y.size()) == 0.0);
      double mean = 0.0;
      for (int j = 0; j < N; ++j) mean += ln[static_cast<std::size_t>(j)];
      CHECK(std::fabs(mean / N) < 1e-6);
    }
  }

  TEST_CASE("sinusoidal embedding and gaussian noise") {
    float e[8];
    sinusoidal_embedding(0.5, 8, 100.0, e);
    CHECK(e[0] == doctest::Approx(std::cos(0.5)));
    CHECK(e[3] == doctest::Approx(std::cos(50.0)));
    CHECK(e[7] == doctest::Approx(std::sin(50.0)));
    std::vector<float> a(10001), b(10001), c(10001);
    gaussian_noise(3, 0, a.data(), a.size());
    gaussian_noise(3, 0, b.data(), b.size());
    gaussian_noise(3, 1, c.data(), c.size());
    CHECK(max_abs_diff(a.data(), b.data(), a.size()) == 0.0);
    CHECK(max_abs_diff(a.data(), c.data(), a.size()) > 0.1);
    double mean = 0.0, sq = 0.0;
    for (float v : a) {
      mean += v;
      sq += static_cast<double>(v) * v;
    }
    mean /= a.size();
    CHECK(std::fabs(mean) < 0.05);
    CHECK(std::fabs(sq / a.size() - 1.0) < 0.05);
  }

  TEST_CASE("predictor: fast path against the reference path, shapes, determinism, errors") {
    const TinyArch arch;
    const WeightFile file =
        parse_weight_bytes(weight_bytes(predictor_header(arch), predictor_tensors(arch, 7)), "tiny.bin");
    const KeyposePredictor p(file);
    CHECK(p.architecture().num_stages == 4);
    CHECK(p.parameters() > 10000);
    const int B = 3, N = 24;
    const auto obs = random_obs(B, arch.obs, 5);
    const Prediction fast = p.sample(obs.data(), B, N, 11);
    const Prediction ref = p.sample(obs.data(), B, N, 11, /*reference=*/true);
    CHECK(fast.keyposes.shape() == Shape{B, N, arch.kp});
    CHECK(fast.confidence.shape() == Shape{B, N});
    CHECK(fast.stage_logits.shape() == Shape{B, arch.stages});
    CHECK(max_abs_diff(fast.keyposes_normalised.data(), ref.keyposes_normalised.data(),
                       static_cast<std::size_t>(fast.keyposes.numel())) < 1e-5);
    CHECK(max_abs_diff(fast.confidence.data(), ref.confidence.data(), static_cast<std::size_t>(B * N)) <
          1e-5);
    CHECK(max_abs_diff(fast.stage_logits.data(), ref.stage_logits.data(), static_cast<std::size_t>(B * 4)) <
          1e-5);
    CHECK(fast.stage == ref.stage);
    for (std::int64_t i = 0; i < fast.confidence.numel(); ++i) CHECK(fast.confidence[i] <= 0.0f);

    // Same seed, same result; the batch is the sum of its rows (any thread count).
    const Prediction again = p.sample(obs.data(), B, N, 11);
    CHECK(max_abs_diff(again.keyposes.data(), fast.keyposes.data(),
                       static_cast<std::size_t>(fast.keyposes.numel())) == 0.0);
    KeyposePredictor serial(file);
    serial.set_threads(1);
    const Prediction one = serial.sample(obs.data(), B, N, 11);
    CHECK(max_abs_diff(one.keyposes.data(), fast.keyposes.data(),
                       static_cast<std::size_t>(fast.keyposes.numel())) == 0.0);
    const Prediction other_seed = p.sample(obs.data(), B, N, 12);
    CHECK(max_abs_diff(other_seed.keyposes.data(), fast.keyposes.data(),
                       static_cast<std::size_t>(fast.keyposes.numel())) > 1e-3);

    // sample_with_noise equals the consistency function applied by hand.
    std::vector<float> z(static_cast<std::size_t>(B) * N * arch.kp), eps(z.size());
    for (int b = 0; b < B; ++b) {
      gaussian_noise(11, 2ull * b, z.data() + static_cast<std::size_t>(b) * N * arch.kp,
                     static_cast<std::size_t>(N) * arch.kp);
      gaussian_noise(11, 2ull * b + 1, eps.data() + static_cast<std::size_t>(b) * N * arch.kp,
                     static_cast<std::size_t>(N) * arch.kp);
    }
    std::vector<float> x(z.size());
    for (std::size_t i = 0; i < z.size(); ++i) x[i] = 80.0f * z[i];
    const Tensor x_hat = p.denoise(obs.data(), B, x.data(), N, 80.0);
    CHECK(max_abs_diff(x_hat.data(), fast.keyposes_normalised.data(), z.size()) < 1e-6);
    // Denormalised outputs follow the keypose statistics (channel 3 is guarded: scale 1).
    std::vector<double> world(z.size());
    p.denormalise_keyposes(fast.keyposes_normalised.data(), world.data(), B * N);
    CHECK(std::fabs(world[3] - (fast.keyposes_normalised[3] + p.keypose_stats().centre(3))) < 1e-6);
    CHECK(std::fabs(fast.keyposes[0] - world[0]) < 1e-6);
    // At sigma_min the consistency function is the identity (boundary condition).
    const Tensor same = p.denoise(obs.data(), B, x_hat.data(), N, 0.002);
    CHECK(max_abs_diff(same.data(), x_hat.data(), z.size()) < 1e-6);

    std::vector<double> bad = obs;
    bad[30] = std::nan("");
    CHECK_THROWS_WITH_AS(p.sample(bad.data(), B, N, 0), "predictor: observation 1, column 7 is not finite",
                         std::invalid_argument);
    CHECK_THROWS_AS(p.sample(obs.data(), B, 0, 0), std::invalid_argument);
    CHECK_THROWS_AS(p.denoise(obs.data(), B, x.data(), N, 0.0), std::invalid_argument);
    CHECK(p.flops(1, 24) > 0.0);
  }

  TEST_CASE("predictor: architecture/weights mismatch is a clear error") {
    TinyArch arch;
    auto tensors = predictor_tensors(arch, 3);
    TinyArch wrong = arch;
    wrong.hidden = 40;
    CHECK_THROWS_WITH_AS(
        KeyposePredictor(parse_weight_bytes(weight_bytes(predictor_header(wrong), tensors), "m.bin")),
        "m.bin: tensor 'in_proj.weight' has shape (48, 11), the architecture in the header needs (40, 11)",
        WeightFileError);
    TinyArch fewer = arch;
    fewer.blocks = 1;
    CHECK_THROWS_AS(
        KeyposePredictor(parse_weight_bytes(weight_bytes(predictor_header(fewer), tensors), "m.bin")),
        WeightFileError);
    std::string header = predictor_header(arch);
    header.replace(header.find("\"silu\""), 6, "\"tanh\"");
    CHECK_THROWS_AS(KeyposePredictor(parse_weight_bytes(weight_bytes(header, tensors), "m.bin")),
                    WeightFileError);
    CHECK_THROWS_WITH_AS(KeyposePredictor(parse_weight_bytes(weight_bytes("\"model\":\"dp\",", {}), "m.bin")),
                         "m.bin: header.model is \"dp\", not a keypose-consistency-predictor",
                         WeightFileError);
  }
}
