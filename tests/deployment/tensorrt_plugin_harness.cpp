// Test driver of the TensorRT plugin (ops/csrc/tensorrt/), built by
// tests/deployment/test_tensorrt_plugin.py with the CUDA emulation (tests/ops/cuda_emulation/):
// the plugin's own source and the op's unchanged .cu kernels, compiled as C++ and linked into
// this executable. It stands in for TensorRT: it loads the creator through the library's
// getCreators entry point, hands over the node's attributes as TensorRT's ONNX parser does
// (ints as kINT32, strings as kCHAR, floats as kFLOAT32), calls the build-phase methods with
// constant dimension expressions, serialises and re-creates the plugin (what an engine file
// holds), attaches it to a context whose GPU allocator is host memory and enqueues it.
//
//   tensorrt_plugin_harness api
//   tensorrt_plugin_harness run DIR N C B H W BLEND [tensor-batch]
//
// `run` reads DIR/{means,covs,features,opacities}.f32 and DIR/batch_ids.i64, writes
// DIR/out.f32, and prints key=value lines (the Python test reads them). Messages the plugin
// logs are printed as "log: ...".
#include <NvInferRuntime.h>

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <iterator>
#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

extern "C" {
void setLoggerFinder(nvinfer1::ILoggerFinder* finder);
nvinfer1::IPluginCreatorInterface* const* getCreators(int32_t& nbCreators);
}

namespace {

using namespace nvinfer1;

class Logger final : public ILogger {
 public:
  void log(Severity, AsciiChar const* msg) noexcept override { std::printf("log: %s\n", msg); }
};

class LoggerFinder final : public ILoggerFinder {
 public:
  ILogger* findLogger() override { return &logger_; }

 private:
  Logger logger_;
};

// Constant dimension expressions: all this driver needs of TensorRT's expression builder.
class ConstImpl final : public apiv::VDimensionExpr {
 public:
  explicit ConstImpl(int64_t v) : v_(v) {}
  bool isConstant() const override { return true; }
  int64_t getConstantValue() const override { return v_; }
  bool isSizeTensor() const override { return false; }

 private:
  int64_t v_;
};

class ConstExpr final : public IDimensionExpr {
 public:
  explicit ConstExpr(int64_t v) : impl_(v) { mImpl = &impl_; }
  ~ConstExpr() noexcept override = default;

 private:
  ConstImpl impl_;
};

class BuilderImpl final : public apiv::VExprBuilder {
 public:
  IDimensionExpr const* constant(int64_t value) override {
    exprs_.push_back(std::make_unique<ConstExpr>(value));
    return exprs_.back().get();
  }
  IDimensionExpr const* operation(DimensionOperation, IDimensionExpr const&,
                                  IDimensionExpr const&) override {
    return nullptr;
  }
  IDimensionExpr const* declareSizeTensor(int32_t, IDimensionExpr const&,
                                          IDimensionExpr const&) override {
    return nullptr;
  }

 private:
  std::vector<std::unique_ptr<ConstExpr>> exprs_;
};

class ExprBuilder final : public IExprBuilder {
 public:
  ExprBuilder() { mImpl = &impl_; }
  ~ExprBuilder() noexcept override = default;

 private:
  BuilderImpl impl_;
};

// "Device" memory is host memory under the emulation; counts what is still allocated.
class HostAllocator final : public IGpuAllocator {
 public:
  void* allocate(uint64_t size, uint64_t alignment, AllocatorFlags) noexcept override {
    void* p = nullptr;
    if (posix_memalign(&p, alignment < 64 ? 64 : alignment, size ? size : 1) != 0) return nullptr;
    ++live;
    ++total;
    return p;
  }
  bool deallocate(void* memory) noexcept override {
    std::free(memory);
    --live;
    return true;
  }
  int live = 0, total = 0;
};

class ResourceContext final : public IPluginResourceContext {
 public:
  explicit ResourceContext(IGpuAllocator* a) : allocator_(a) {}
  IGpuAllocator* getGpuAllocator() const noexcept override { return allocator_; }
  IErrorRecorder* getErrorRecorder() const noexcept override { return nullptr; }

 private:
  IGpuAllocator* allocator_;
};

IPluginCreatorV3One* creator() {
  int32_t n = 0;
  IPluginCreatorInterface* const* all = getCreators(n);
  if (n != 1) return nullptr;
  return static_cast<IPluginCreatorV3One*>(all[0]);
}

// The fields TensorRT's ONNX parser makes of the node's attributes.
struct NodeFields {
  NodeFields(int32_t c, int32_t b, int32_t h, int32_t w, std::string mode)
      : channels(c), batch_size(b), height(h), width(w), blend(std::move(mode)) {}
  int32_t channels, batch_size, height, width;
  std::string blend;
  float min_alpha = 1.0f / 255.0f, max_alpha = 0.99f, min_transmittance = 1e-4f,
        footprint_sigmas = 3.0f;
  std::vector<PluginField> fields;
  PluginFieldCollection fc{};

  PluginFieldCollection const* collection() {
    fields = {PluginField("channels", &channels, PluginFieldType::kINT32, 1),
              PluginField("batch_size", &batch_size, PluginFieldType::kINT32, 1),
              PluginField("height", &height, PluginFieldType::kINT32, 1),
              PluginField("width", &width, PluginFieldType::kINT32, 1),
              PluginField("blend", blend.c_str(), PluginFieldType::kCHAR,
                          static_cast<int32_t>(blend.size() + 1)),
              PluginField("min_alpha", &min_alpha, PluginFieldType::kFLOAT32, 1),
              PluginField("max_alpha", &max_alpha, PluginFieldType::kFLOAT32, 1),
              PluginField("min_transmittance", &min_transmittance, PluginFieldType::kFLOAT32, 1),
              PluginField("footprint_sigmas", &footprint_sigmas, PluginFieldType::kFLOAT32, 1)};
    fc.nbFields = static_cast<int32_t>(fields.size());
    fc.fields = fields.data();
    return &fc;
  }
};

template <typename T>
std::vector<T> read_file(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  std::vector<char> bytes((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  std::vector<T> out(bytes.size() / sizeof(T));
  if (!out.empty()) std::memcpy(out.data(), bytes.data(), out.size() * sizeof(T));
  return out;
}

Dims dims(std::initializer_list<int64_t> d) {
  Dims out{};
  out.nbDims = static_cast<int32_t>(d.size());
  int i = 0;
  for (int64_t v : d) out.d[i++] = v;
  return out;
}

PluginTensorDesc desc(Dims d, DataType t) {
  PluginTensorDesc out{};
  out.dims = d;
  out.type = t;
  out.format = TensorFormat::kLINEAR;
  out.scale = 1.0f;
  return out;
}

int api() {
  IPluginCreatorV3One* c = creator();
  if (!c) return 1;
  std::printf("name=%s\nversion=%s\nnamespace=%s\ninterface=%s\n", c->getPluginName(),
              c->getPluginVersion(), c->getPluginNamespace(), c->getInterfaceInfo().kind);
  PluginFieldCollection const* names = c->getFieldNames();
  std::string list;
  for (int32_t i = 0; i < names->nbFields; ++i)
    list += std::string(i ? "," : "") + names->fields[i].name;
  std::printf("fields=%s\n", list.c_str());
  // bad fields: each makes createPlugin return null and log why
  NodeFields bad{8, 1, 16, 16, "max"};
  std::printf("bad_blend=%d\n", c->createPlugin("n", bad.collection(), TensorRTPhase::kBUILD) ==
                                     nullptr);
  NodeFields thr{8, 1, 16, 16, "alpha"};
  thr.min_alpha = 0.01f;
  std::printf("bad_threshold=%d\n",
              c->createPlugin("n", thr.collection(), TensorRTPhase::kBUILD) == nullptr);
  NodeFields ok{8, 1, 16, 16, "sum"};
  PluginFieldCollection const* fc = ok.collection();
  PluginFieldCollection missing{fc->nbFields - 1, fc->fields + 1};  // no channels
  std::printf("missing_channels=%d\n",
              c->createPlugin("n", &missing, TensorRTPhase::kBUILD) == nullptr);
  std::unique_ptr<IPluginV3> plugin(c->createPlugin("n", ok.collection(), TensorRTPhase::kBUILD));
  if (!plugin) return 1;
  auto* core = static_cast<IPluginV3OneCore*>(plugin->getCapabilityInterface(PluginCapabilityType::kCORE));
  auto* build = static_cast<IPluginV3OneBuild*>(plugin->getCapabilityInterface(PluginCapabilityType::kBUILD));
  auto* run = static_cast<IPluginV3OneRuntime*>(plugin->getCapabilityInterface(PluginCapabilityType::kRUNTIME));
  std::printf("capabilities=%d\ncore_name=%s\nnb_outputs=%d\n", core && build && run,
              core->getPluginName(), build->getNbOutputs());
  // formats: float32 linear everywhere but batch_ids (int64); nothing else
  DynamicPluginTensorDesc io[6]{};
  const DataType types[6] = {DataType::kFLOAT, DataType::kFLOAT, DataType::kFLOAT,
                             DataType::kFLOAT, DataType::kINT64, DataType::kFLOAT};
  std::string formats;
  for (int pos = 0; pos < 6; ++pos) {
    io[pos].desc = desc(dims({1}), types[pos]);
    const bool want = build->supportsFormatCombination(pos, io, 5, 1);
    io[pos].desc.type = pos == 4 ? DataType::kINT32 : DataType::kHALF;
    const bool other = build->supportsFormatCombination(pos, io, 5, 1);
    io[pos].desc.type = types[pos];
    io[pos].desc.format = TensorFormat::kHWC;
    const bool layout = build->supportsFormatCombination(pos, io, 5, 1);
    io[pos].desc.format = TensorFormat::kLINEAR;
    formats += (want && !other && !layout) ? "1" : "0";
  }
  std::printf("formats=%s\n", formats.c_str());
  DataType out_type = DataType::kHALF;
  std::printf("out_type_float=%d\n",
              build->getOutputDataTypes(&out_type, 1, types, 5) == 0 &&
                  out_type == DataType::kFLOAT);
  // shapes: a static batch (the field), a shape-input batch, a tensor batch (refused)
  ExprBuilder eb;
  DimsExprs in[6]{};
  const int64_t cols[5] = {2, 3, 8, 0, 0};
  for (int i = 0; i < 5; ++i) {
    in[i].nbDims = i < 3 ? 2 : 1;
    in[i].d[0] = eb.constant(100);
    if (i < 3) in[i].d[1] = eb.constant(cols[i]);
  }
  DimsExprs out{};
  const int32_t st = build->getOutputShapes(in, 5, nullptr, 0, &out, 1, eb);
  std::printf("static_shape=%d,%lld,%lld,%lld,%lld\n", st,
              static_cast<long long>(out.d[0]->getConstantValue()),
              static_cast<long long>(out.d[1]->getConstantValue()),
              static_cast<long long>(out.d[2]->getConstantValue()),
              static_cast<long long>(out.d[3]->getConstantValue()));
  DimsExprs batch{};
  batch.nbDims = 1;
  batch.d[0] = eb.constant(3);
  const int32_t sh = build->getOutputShapes(in, 5, &batch, 1, &out, 1, eb);
  std::printf("shape_input_batch=%d,%lld\n", sh,
              static_cast<long long>(out.d[0]->getConstantValue()));
  in[5].nbDims = 0;
  std::printf("tensor_batch_refused=%d\n", build->getOutputShapes(in, 6, nullptr, 0, &out, 1, eb) != 0);
  in[2].d[1] = eb.constant(5);
  std::printf("channel_mismatch_refused=%d\n",
              build->getOutputShapes(in, 5, nullptr, 0, &out, 1, eb) != 0);
  // serialisation round trip
  PluginFieldCollection const* ser = run->getFieldsToSerialize();
  std::unique_ptr<IPluginV3> again(c->createPlugin("n", ser, TensorRTPhase::kRUNTIME));
  std::printf("round_trip=%d\n", again != nullptr);
  return 0;
}

int run_case(int argc, char** argv) {
  const std::string dir = argv[2];
  const int64_t N = std::atoll(argv[3]), C = std::atoll(argv[4]), B = std::atoll(argv[5]),
                H = std::atoll(argv[6]), W = std::atoll(argv[7]);
  const std::string blend = argv[8];
  const bool tensor_batch = argc > 9 && std::string(argv[9]) == "tensor-batch";
  auto means = read_file<float>(dir + "/means.f32");
  auto covs = read_file<float>(dir + "/covs.f32");
  auto features = read_file<float>(dir + "/features.f32");
  auto opacities = read_file<float>(dir + "/opacities.f32");
  auto batch_ids = read_file<int64_t>(dir + "/batch_ids.i64");

  IPluginCreatorV3One* c = creator();
  // batch_size as exported: the export-time batch (1); the real one comes as a shape input
  NodeFields node{static_cast<int32_t>(C), 1, static_cast<int32_t>(H), static_cast<int32_t>(W),
                  blend};
  std::unique_ptr<IPluginV3> built(c->createPlugin("splat", node.collection(), TensorRTPhase::kBUILD));
  if (!built) return 2;
  auto* build = static_cast<IPluginV3OneBuild*>(built->getCapabilityInterface(PluginCapabilityType::kBUILD));
  ExprBuilder eb;
  DimsExprs in[6]{};
  const int64_t cols[5] = {2, 3, C, 0, 0};
  for (int i = 0; i < 5; ++i) {
    in[i].nbDims = i < 3 ? 2 : 1;
    in[i].d[0] = eb.constant(N);
    if (i < 3) in[i].d[1] = eb.constant(cols[i]);
  }
  DimsExprs batch{};
  batch.nbDims = 1;
  batch.d[0] = eb.constant(B);
  DimsExprs out_expr{};
  const int32_t shapes = tensor_batch ? build->getOutputShapes(in, 6, nullptr, 0, &out_expr, 1, eb)
                                      : build->getOutputShapes(in, 5, &batch, 1, &out_expr, 1, eb);
  std::printf("get_output_shapes=%d\n", shapes);
  if (shapes != 0) return 0;
  const Dims in_dims[5] = {dims({N, 2}), dims({N, 3}), dims({N, C}), dims({N}), dims({N})};
  const DataType types[5] = {DataType::kFLOAT, DataType::kFLOAT, DataType::kFLOAT,
                             DataType::kFLOAT, DataType::kINT64};
  const Dims out_dims = dims({out_expr.d[0]->getConstantValue(), out_expr.d[1]->getConstantValue(),
                              out_expr.d[2]->getConstantValue(), out_expr.d[3]->getConstantValue()});
  DynamicPluginTensorDesc dyn_in[5]{}, dyn_out{};
  PluginTensorDesc pin[5], pout = desc(out_dims, DataType::kFLOAT);
  for (int i = 0; i < 5; ++i) {
    pin[i] = desc(in_dims[i], types[i]);
    dyn_in[i].desc = pin[i];
  }
  dyn_out.desc = pout;
  std::printf("configure=%d\n", build->configurePlugin(dyn_in, 5, &dyn_out, 1));
  // an engine holds the serialised fields; the runtime re-creates the plugin from them
  auto* build_rt = static_cast<IPluginV3OneRuntime*>(built->getCapabilityInterface(PluginCapabilityType::kRUNTIME));
  std::unique_ptr<IPluginV3> loaded(
      c->createPlugin("splat", build_rt->getFieldsToSerialize(), TensorRTPhase::kRUNTIME));
  if (!loaded) return 3;
  HostAllocator allocator;
  ResourceContext ctx(&allocator);
  auto* loaded_rt = static_cast<IPluginV3OneRuntime*>(loaded->getCapabilityInterface(PluginCapabilityType::kRUNTIME));
  std::unique_ptr<IPluginV3> attached(loaded_rt->attachToContext(&ctx));
  auto* rt = static_cast<IPluginV3OneRuntime*>(attached->getCapabilityInterface(PluginCapabilityType::kRUNTIME));
  std::printf("shape_change=%d\n", rt->onShapeChange(pin, 5, &pout, 1));
  std::vector<float> out(static_cast<std::size_t>(out_dims.d[0] * C * H * W), -7.0f);
  const void* inputs[5] = {means.data(), covs.data(), features.data(), opacities.data(),
                           batch_ids.data()};
  void* outputs[1] = {out.data()};
  const int32_t rc = rt->enqueue(pin, &pout, inputs, outputs, nullptr, nullptr);
  std::printf("enqueue=%d\nallocations=%d\nlive_allocations=%d\n", rc, allocator.total,
              allocator.live);
  std::ofstream f(dir + "/out.f32", std::ios::binary);
  f.write(reinterpret_cast<const char*>(out.data()),
          static_cast<std::streamsize>(out.size() * sizeof(float)));
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  static LoggerFinder finder;
  setLoggerFinder(&finder);
  if (argc >= 2 && std::string(argv[1]) == "api") return api();
  if (argc >= 9 && std::string(argv[1]) == "run") return run_case(argc, argv);
  std::fprintf(stderr, "usage: %s api | run DIR N C B H W BLEND [tensor-batch]\n", argv[0]);
  return 64;
}
