// The TensorRT plugin of rasterize_bev_gaussians_trt.h: fields, shapes, formats, enqueue.
#include "rasterize_bev_gaussians_trt.h"

#include <cuda_runtime_api.h>

#include <cmath>
#include <cstring>
#include <exception>
#include <new>
#include <string>
#include <utility>
#include <vector>

#include "../rasterize_bev_gaussians_constants.h"

namespace gaussian_lss {
namespace tensorrt {
namespace {

using nvinfer1::DataType;
using nvinfer1::PluginField;
using nvinfer1::PluginFieldType;

nvinfer1::ILoggerFinder* g_logger_finder = nullptr;

// Errors go to TensorRT's logger (the one the application gave TensorRT, found through the
// ILoggerFinder TensorRT hands to the library); before that, nowhere.
void log_error(const std::string& msg) {
  if (!g_logger_finder) return;
  if (nvinfer1::ILogger* logger = g_logger_finder->findLogger()) {
    const std::string line = std::string(kPluginName) + ": " + msg;
    logger->log(nvinfer1::ILogger::Severity::kERROR, line.c_str());
  }
}

struct ThresholdField {
  const char* name;
  double value;
};
constexpr ThresholdField kThresholds[] = {{"min_alpha", kMinAlpha},
                                          {"max_alpha", kMaxAlpha},
                                          {"min_transmittance", kMinTransmittance},
                                          {"footprint_sigmas", kFootprintSigmas}};

bool read_int(const PluginField& f, int32_t* out, std::string* error) {
  if (f.length != 1 || !f.data ||
      (f.type != PluginFieldType::kINT32 && f.type != PluginFieldType::kINT64)) {
    *error = std::string("field ") + f.name + " must be one int32 (or int64)";
    return false;
  }
  const int64_t v = f.type == PluginFieldType::kINT32
                        ? *static_cast<const int32_t*>(f.data)
                        : *static_cast<const int64_t*>(f.data);
  if (v < 0 || v >= (int64_t{1} << 30)) {
    *error = std::string("field ") + f.name + " = " + std::to_string(v) +
             " must lie in [0, 2^30)";
    return false;
  }
  *out = static_cast<int32_t>(v);
  return true;
}

bool read_float(const PluginField& f, double* out, std::string* error) {
  if (f.length != 1 || !f.data ||
      (f.type != PluginFieldType::kFLOAT32 && f.type != PluginFieldType::kFLOAT64)) {
    *error = std::string("field ") + f.name + " must be one float32 (or float64)";
    return false;
  }
  *out = f.type == PluginFieldType::kFLOAT32 ? *static_cast<const float*>(f.data)
                                             : *static_cast<const double*>(f.data);
  return true;
}

// Where the launchers' scratch and list memory comes from: the context's GPU allocator. Every
// block is kept until release(), which synchronises the stream first (an allocator without
// stream-ordered frees would otherwise free memory that queued work still reads).
struct Scratch {
  nvinfer1::IGpuAllocator* allocator;
  cudaStream_t stream;
  std::vector<void*> blocks;

  void* allocate(std::size_t bytes) {
    void* p = allocator->allocateAsync(bytes < 256 ? 256 : bytes, 256, 0, stream);
    if (p) blocks.push_back(p);
    return p;
  }
  cudaError_t release() {
    const cudaError_t err = cudaStreamSynchronize(stream);
    for (void* p : blocks) allocator->deallocateAsync(p, stream);
    blocks.clear();
    return err;
  }
};

void* allocate_scratch(void* context, std::size_t bytes) {
  return static_cast<Scratch*>(context)->allocate(bytes);
}

int32_t* allocate_lists(void* context, int64_t num_pairs) {
  return static_cast<int32_t*>(static_cast<Scratch*>(context)->allocate(
      static_cast<std::size_t>(num_pairs) * sizeof(int32_t)));
}

std::string describe(const cuda::Result& r) {
  std::string msg = std::string(cuda::status_message(r.status)) + " (" + r.where + ")";
  if (r.status == cuda::Status::kCudaError) msg += ": " + std::string(cudaGetErrorString(r.cuda_error));
  if (r.index >= 0) msg += ", Gaussian " + std::to_string(r.index);
  return msg;
}

// The dims of the five tensor inputs: (N, 2), (N, 3), (N, C), (N,), (N,).
bool check_input_dims(const nvinfer1::Dims* dims, int32_t channels, std::string* error) {
  static const char* names[kNumTensorInputs] = {"means", "covs", "features", "opacities",
                                                "batch_ids"};
  const int32_t ranks[kNumTensorInputs] = {2, 2, 2, 1, 1};
  const int64_t cols[kNumTensorInputs] = {2, 3, channels, -1, -1};
  for (int32_t i = 0; i < kNumTensorInputs; ++i) {
    if (dims[i].nbDims != ranks[i]) {
      *error = std::string("input ") + names[i] + " has rank " + std::to_string(dims[i].nbDims) +
               ", expected " + std::to_string(ranks[i]);
      return false;
    }
    if (ranks[i] == 2 && dims[i].d[1] >= 0 && dims[i].d[1] != cols[i]) {
      *error = std::string("input ") + names[i] + " has " + std::to_string(dims[i].d[1]) +
               " columns, expected " + std::to_string(cols[i]) +
               (i == 2 ? " (the node's channels attribute)" : "");
      return false;
    }
    if (dims[i].d[0] >= 0 && dims[0].d[0] >= 0 && dims[i].d[0] != dims[0].d[0]) {
      *error = std::string("input ") + names[i] + " has " + std::to_string(dims[i].d[0]) +
               " rows, means has " + std::to_string(dims[0].d[0]) + " (one per Gaussian)";
      return false;
    }
  }
  return true;
}

}  // namespace

bool parse_fields(const nvinfer1::PluginFieldCollection* fc, Attributes* out,
                  std::string* error) {
  Attributes a;
  bool have_channels = false, have_height = false, have_width = false;
  const int32_t n = fc ? fc->nbFields : 0;
  for (int32_t i = 0; i < n; ++i) {
    const PluginField& f = fc->fields[i];
    if (!f.name) {
      *error = "a field without a name";
      return false;
    }
    const std::string name = f.name;
    bool ok = true;
    if (name == "channels") {
      ok = read_int(f, &a.channels, error);
      have_channels = true;
    } else if (name == "batch_size") {
      ok = read_int(f, &a.batch_size, error);
    } else if (name == "height") {
      ok = read_int(f, &a.height, error);
      have_height = true;
    } else if (name == "width") {
      ok = read_int(f, &a.width, error);
      have_width = true;
    } else if (name == "blend") {
      if (f.type != PluginFieldType::kCHAR || !f.data || f.length < 0) {
        *error = "field blend must be a string (kCHAR)";
        return false;
      }
      const char* s = static_cast<const char*>(f.data);
      a.blend.assign(s, strnlen(s, static_cast<std::size_t>(f.length)));
      if (a.blend != "alpha" && a.blend != "sum") {
        *error = "field blend must be 'alpha' or 'sum', got '" + a.blend + "'";
        return false;
      }
    } else {
      const ThresholdField* known = nullptr;
      for (const auto& t : kThresholds)
        if (name == t.name) known = &t;
      if (!known) {
        *error = "unknown field " + name;
        return false;
      }
      double v = 0.0;
      ok = read_float(f, &v, error);
      if (ok && std::abs(v - known->value) > 1e-6 * std::abs(known->value)) {
        *error = "field " + name + " = " + std::to_string(v) + ", but the kernels fix it at " +
                 std::to_string(known->value);
        return false;
      }
    }
    if (!ok) return false;
  }
  if (!have_channels || !have_height || !have_width) {
    *error = std::string("missing field ") +
             (!have_channels ? "channels" : !have_height ? "height" : "width");
    return false;
  }
  if (a.height == 0 || a.width == 0) {
    *error = "height and width must be positive, got " + std::to_string(a.height) + " x " +
             std::to_string(a.width);
    return false;
  }
  *out = std::move(a);
  return true;
}

// ------------------------------------------------------------------------------ plugin

RasterizePlugin::RasterizePlugin(Attributes attrs) : attrs_(std::move(attrs)) {}

nvinfer1::IPluginCapability* RasterizePlugin::getCapabilityInterface(
    nvinfer1::PluginCapabilityType type) noexcept {
  switch (type) {
    case nvinfer1::PluginCapabilityType::kCORE:
      return static_cast<nvinfer1::IPluginV3OneCore*>(this);
    case nvinfer1::PluginCapabilityType::kBUILD:
      return static_cast<nvinfer1::IPluginV3OneBuild*>(this);
    case nvinfer1::PluginCapabilityType::kRUNTIME:
      return static_cast<nvinfer1::IPluginV3OneRuntime*>(this);
  }
  return nullptr;
}

nvinfer1::IPluginV3* RasterizePlugin::clone() noexcept {
  auto* copy = new (std::nothrow) RasterizePlugin(attrs_);
  if (copy) copy->allocator_ = allocator_;
  return copy;
}

int32_t RasterizePlugin::configurePlugin(nvinfer1::DynamicPluginTensorDesc const* in,
                                         int32_t nbInputs,
                                         nvinfer1::DynamicPluginTensorDesc const*,
                                         int32_t nbOutputs) noexcept {
  if (nbInputs != kNumTensorInputs || nbOutputs != 1) {
    log_error("configurePlugin: expected 5 tensor inputs and 1 output, got " +
              std::to_string(nbInputs) + " and " + std::to_string(nbOutputs));
    return -1;
  }
  nvinfer1::Dims dims[kNumTensorInputs];
  for (int32_t i = 0; i < kNumTensorInputs; ++i) dims[i] = in[i].desc.dims;
  std::string error;
  if (!check_input_dims(dims, attrs_.channels, &error)) {
    log_error("configurePlugin: " + error);
    return -1;
  }
  return 0;
}

int32_t RasterizePlugin::getOutputDataTypes(DataType* outputTypes, int32_t nbOutputs,
                                            DataType const* inputTypes,
                                            int32_t nbInputs) const noexcept {
  if (nbOutputs != 1 || nbInputs != kNumTensorInputs) return -1;
  for (int32_t i = 0; i < kNumTensorInputs; ++i) {
    const DataType want = i == 4 ? DataType::kINT64 : DataType::kFLOAT;
    if (inputTypes[i] != want) {
      log_error("input " + std::to_string(i) + " must be " + (i == 4 ? "int64" : "float32"));
      return -1;
    }
  }
  outputTypes[0] = DataType::kFLOAT;
  return 0;
}

int32_t RasterizePlugin::getOutputShapes(nvinfer1::DimsExprs const* inputs, int32_t nbInputs,
                                         nvinfer1::DimsExprs const* shapeInputs,
                                         int32_t nbShapeInputs, nvinfer1::DimsExprs* outputs,
                                         int32_t nbOutputs,
                                         nvinfer1::IExprBuilder& exprBuilder) noexcept {
  if (nbInputs == kNumTensorInputs + 1) {
    log_error("the batch_size input (the sixth) reached the plugin as a tensor; it must be a "
              "shape input: export the node with the attribute "
              "tensorrt_plugin_shape_input_indices = [5] (tools/deployment/export_onnx.py "
              "does)");
    return -1;
  }
  if (nbInputs != kNumTensorInputs || nbOutputs != 1 || nbShapeInputs > 1) {
    log_error("expected 5 tensor inputs, at most one shape input and 1 output, got " +
              std::to_string(nbInputs) + ", " + std::to_string(nbShapeInputs) + " and " +
              std::to_string(nbOutputs));
    return -1;
  }
  if (inputs[2].nbDims != 2) {
    log_error("features must be (N, C), got rank " + std::to_string(inputs[2].nbDims));
    return -1;
  }
  if (inputs[2].d[1]->isConstant() && inputs[2].d[1]->getConstantValue() != attrs_.channels) {
    log_error("features have " + std::to_string(inputs[2].d[1]->getConstantValue()) +
              " channels, the node's attribute channels is " + std::to_string(attrs_.channels));
    return -1;
  }
  nvinfer1::IDimensionExpr const* batch = nullptr;
  if (nbShapeInputs == 1) {
    // a scalar shape tensor: one value ("dimension")
    if (shapeInputs[0].nbDims != 1) {
      log_error("the batch_size shape input must hold one value, got " +
                std::to_string(shapeInputs[0].nbDims));
      return -1;
    }
    batch = shapeInputs[0].d[0];
  } else {
    if (attrs_.batch_size < 0) {
      log_error("no batch_size field and no batch_size shape input");
      return -1;
    }
    batch = exprBuilder.constant(attrs_.batch_size);
  }
  outputs[0].nbDims = 4;
  outputs[0].d[0] = batch;
  outputs[0].d[1] = exprBuilder.constant(attrs_.channels);
  outputs[0].d[2] = exprBuilder.constant(attrs_.height);
  outputs[0].d[3] = exprBuilder.constant(attrs_.width);
  return 0;
}

bool RasterizePlugin::supportsFormatCombination(int32_t pos,
                                                nvinfer1::DynamicPluginTensorDesc const* inOut,
                                                int32_t nbInputs, int32_t nbOutputs) noexcept {
  if (nbInputs != kNumTensorInputs || nbOutputs != 1 || pos < 0 ||
      pos >= kNumTensorInputs + 1)
    return false;
  const nvinfer1::PluginTensorDesc& d = inOut[pos].desc;
  const DataType want = pos == 4 ? DataType::kINT64 : DataType::kFLOAT;
  return d.type == want && d.format == nvinfer1::TensorFormat::kLINEAR;
}

int32_t RasterizePlugin::onShapeChange(nvinfer1::PluginTensorDesc const* in, int32_t nbInputs,
                                       nvinfer1::PluginTensorDesc const* out,
                                       int32_t nbOutputs) noexcept {
  if (nbInputs != kNumTensorInputs || nbOutputs != 1) return -1;
  nvinfer1::Dims dims[kNumTensorInputs];
  for (int32_t i = 0; i < kNumTensorInputs; ++i) dims[i] = in[i].dims;
  std::string error;
  if (!check_input_dims(dims, attrs_.channels, &error)) {
    log_error(error);
    return -1;
  }
  const nvinfer1::Dims& o = out[0].dims;
  if (o.nbDims != 4 || o.d[1] != attrs_.channels || o.d[2] != attrs_.height ||
      o.d[3] != attrs_.width) {
    log_error("the output must be (B, channels, height, width)");
    return -1;
  }
  return 0;
}

int32_t RasterizePlugin::enqueue(nvinfer1::PluginTensorDesc const* inputDesc,
                                 nvinfer1::PluginTensorDesc const* outputDesc,
                                 void const* const* inputs, void* const* outputs, void*,
                                 cudaStream_t stream) noexcept {
  try {
    if (!allocator_) {
      log_error("enqueue: no GPU allocator (attachToContext was not called with one)");
      return -1;
    }
    const int64_t B = outputDesc[0].dims.d[0];
    const int64_t H = attrs_.height, W = attrs_.width;
    cuda::GaussianInputs<float> in;
    in.means = static_cast<const float*>(inputs[0]);
    in.covs = static_cast<const float*>(inputs[1]);
    in.features = static_cast<const float*>(inputs[2]);
    in.opacities = static_cast<const float*>(inputs[3]);
    in.batch_ids = static_cast<const int64_t*>(inputs[4]);
    in.num_gaussians = inputDesc[2].dims.d[0];
    in.channels = attrs_.channels;
    in.batch_size = B;
    in.height = H;
    in.width = W;
    in.blend = attrs_.blend == "sum" ? cuda::Blend::kSum : cuda::Blend::kAlpha;

    Scratch scratch{allocator_, stream, {}};
    const std::size_t pixels = static_cast<std::size_t>(B * H * W);
    const int64_t tiles = B * ((H + cuda::kTileSize - 1) / cuda::kTileSize) *
                          ((W + cuda::kTileSize - 1) / cuda::kTileSize);
    cuda::ForwardOutputs<float> o;
    o.out = static_cast<float*>(outputs[0]);
    o.final_T = static_cast<float*>(scratch.allocate(pixels * sizeof(float)));
    o.n_contrib = static_cast<int32_t*>(scratch.allocate(pixels * sizeof(int32_t)));
    o.tile_offsets = static_cast<int32_t*>(
        scratch.allocate(static_cast<std::size_t>(tiles) * sizeof(int32_t)));
    o.flatten_ids = cuda::ListAllocator{&allocate_lists, &scratch};
    cuda::Result r;
    if (!o.final_T || !o.n_contrib || !o.tile_offsets) {
      r.status = cuda::Status::kAllocationFailed;
      r.where = "the forward's per-pixel state";
    } else {
      r = cuda::rasterize_forward(in, o, cuda::ScratchAllocator{&allocate_scratch, &scratch},
                                  stream);
    }
    const cudaError_t sync = scratch.release();
    if (!r.ok()) {
      log_error("enqueue: " + describe(r));
      return -1;
    }
    if (sync != cudaSuccess) {
      log_error(std::string("enqueue: cudaStreamSynchronize failed: ") +
                cudaGetErrorString(sync));
      return -1;
    }
    return 0;
  } catch (const std::exception& e) {
    log_error(std::string("enqueue: ") + e.what());
    return -1;
  }
}

nvinfer1::IPluginV3* RasterizePlugin::attachToContext(
    nvinfer1::IPluginResourceContext* context) noexcept {
  auto* copy = static_cast<RasterizePlugin*>(clone());
  if (copy && context) copy->allocator_ = context->getGpuAllocator();
  return copy;
}

nvinfer1::PluginFieldCollection const* RasterizePlugin::getFieldsToSerialize() noexcept {
  fields_.clear();
  fields_.emplace_back("channels", &attrs_.channels, PluginFieldType::kINT32, 1);
  fields_.emplace_back("batch_size", &attrs_.batch_size, PluginFieldType::kINT32, 1);
  fields_.emplace_back("height", &attrs_.height, PluginFieldType::kINT32, 1);
  fields_.emplace_back("width", &attrs_.width, PluginFieldType::kINT32, 1);
  fields_.emplace_back("blend", attrs_.blend.c_str(), PluginFieldType::kCHAR,
                       static_cast<int32_t>(attrs_.blend.size() + 1));
  field_collection_.nbFields = static_cast<int32_t>(fields_.size());
  field_collection_.fields = fields_.data();
  return &field_collection_;
}

// ------------------------------------------------------------------------------ creator

RasterizePluginCreator::RasterizePluginCreator() {
  for (const char* name : {"channels", "batch_size", "height", "width"})
    field_names_.emplace_back(name, nullptr, PluginFieldType::kINT32, 1);
  field_names_.emplace_back("blend", nullptr, PluginFieldType::kCHAR, 1);
  for (const auto& t : kThresholds)
    field_names_.emplace_back(t.name, nullptr, PluginFieldType::kFLOAT32, 1);
  field_collection_.nbFields = static_cast<int32_t>(field_names_.size());
  field_collection_.fields = field_names_.data();
}

nvinfer1::PluginFieldCollection const* RasterizePluginCreator::getFieldNames() noexcept {
  return &field_collection_;
}

nvinfer1::IPluginV3* RasterizePluginCreator::createPlugin(nvinfer1::AsciiChar const* name,
                                                          nvinfer1::PluginFieldCollection const* fc,
                                                          nvinfer1::TensorRTPhase) noexcept {
  Attributes attrs;
  std::string error;
  try {
    if (!parse_fields(fc, &attrs, &error)) {
      log_error(std::string("node ") + (name ? name : "?") + ": " + error);
      return nullptr;
    }
    return new RasterizePlugin(std::move(attrs));
  } catch (const std::exception& e) {
    log_error(std::string("createPlugin: ") + e.what());
    return nullptr;
  }
}

}  // namespace tensorrt
}  // namespace gaussian_lss

extern "C" {

void setLoggerFinder(nvinfer1::ILoggerFinder* finder) {
  gaussian_lss::tensorrt::g_logger_finder = finder;
}

nvinfer1::IPluginCreatorInterface* const* getCreators(int32_t& nbCreators) {
  static gaussian_lss::tensorrt::RasterizePluginCreator creator;
  static nvinfer1::IPluginCreatorInterface* const creators[] = {&creator};
  nbCreators = 1;
  return creators;
}

}  // extern "C"
