// TensorRT plugin for the node gaussian_lss::RasterizeBEVGaussians (what gaussianlss_ops.onnx
// exports), run by the op's CUDA kernels (../cuda/rasterize_bev_gaussians_cuda.h).
//
// An IPluginV3 (TensorRT >= 10; written against the 11.4 headers that
// tools/deployment/fetch_tensorrt_headers.py installs) with its creator, registered under the
// name "RasterizeBEVGaussians", version "1", the empty namespace: what TensorRT's ONNX parser
// looks up for a node of that op type (its fallback plugin importer; the node's domain is not
// part of the lookup). The library exports getCreators / setLoggerFinder, so
// IPluginRegistry::loadLibrary, trtexec --dynamicPlugins or, in Python,
// tensorrt.get_plugin_registry().load_library(path) registers it.
//
// The node's attributes arrive as plugin fields (the parser turns ONNX ints into kINT32,
// floats into kFLOAT32, strings into kCHAR): channels, batch_size, height, width, blend and
// the op's fixed thresholds (checked against ../rasterize_bev_gaussians_constants.h, as the
// ONNX Runtime kernel does). Inputs: means (N, 2), covs (N, 3), features (N, C),
// opacities (N,) as float32 and batch_ids (N,) as int64, N dynamic. The optional sixth input,
// the batch size B as an int64 scalar, must reach the plugin as a shape input (the exporter
// adds the node attribute tensorrt_plugin_shape_input_indices = [5], which the parser reads);
// without it B is the batch_size field. Output: the (B, C, H, W) float32 image.
//
// Memory: the launchers ask for scratch of data-dependent size (the Gaussian-tile pairs), so
// the plugin allocates through the execution context's GPU allocator
// (IPluginResourceContext::getGpuAllocator, handed over in attachToContext) and frees after
// synchronising the stream; the forward itself synchronises once (it reads the pair count
// back). So enqueue is not CUDA-graph capturable.
#pragma once

#include <NvInferRuntime.h>

#include <cstdint>
#include <string>
#include <vector>

#include "../cuda/rasterize_bev_gaussians_cuda.h"

namespace gaussian_lss {
namespace tensorrt {

constexpr char kPluginName[] = "RasterizeBEVGaussians";
constexpr char kPluginVersion[] = "1";
constexpr char kPluginNamespace[] = "";
constexpr int32_t kNumTensorInputs = 5;  // means, covs, features, opacities, batch_ids

// The node's attributes.
struct Attributes {
  int32_t channels = -1;
  int32_t batch_size = -1;  // B when the batch size is not a shape input
  int32_t height = -1;
  int32_t width = -1;
  std::string blend = "alpha";
};

// Reads and checks plugin fields (unknown names, wrong types or lengths, missing required
// fields, thresholds other than the kernels' are errors). False with `*error` set on failure.
bool parse_fields(const nvinfer1::PluginFieldCollection* fc, Attributes* out,
                  std::string* error);

class RasterizePlugin final : public nvinfer1::IPluginV3,
                              public nvinfer1::IPluginV3OneCore,
                              public nvinfer1::IPluginV3OneBuild,
                              public nvinfer1::IPluginV3OneRuntime {
 public:
  explicit RasterizePlugin(Attributes attrs);

  // IPluginV3
  nvinfer1::IPluginCapability* getCapabilityInterface(
      nvinfer1::PluginCapabilityType type) noexcept override;
  nvinfer1::IPluginV3* clone() noexcept override;

  // IPluginV3OneCore
  nvinfer1::AsciiChar const* getPluginName() const noexcept override { return kPluginName; }
  nvinfer1::AsciiChar const* getPluginVersion() const noexcept override {
    return kPluginVersion;
  }
  nvinfer1::AsciiChar const* getPluginNamespace() const noexcept override {
    return kPluginNamespace;
  }

  // IPluginV3OneBuild
  int32_t configurePlugin(nvinfer1::DynamicPluginTensorDesc const* in, int32_t nbInputs,
                          nvinfer1::DynamicPluginTensorDesc const* out,
                          int32_t nbOutputs) noexcept override;
  int32_t getOutputDataTypes(nvinfer1::DataType* outputTypes, int32_t nbOutputs,
                             nvinfer1::DataType const* inputTypes,
                             int32_t nbInputs) const noexcept override;
  int32_t getOutputShapes(nvinfer1::DimsExprs const* inputs, int32_t nbInputs,
                          nvinfer1::DimsExprs const* shapeInputs, int32_t nbShapeInputs,
                          nvinfer1::DimsExprs* outputs, int32_t nbOutputs,
                          nvinfer1::IExprBuilder& exprBuilder) noexcept override;
  bool supportsFormatCombination(int32_t pos, nvinfer1::DynamicPluginTensorDesc const* inOut,
                                 int32_t nbInputs, int32_t nbOutputs) noexcept override;
  int32_t getNbOutputs() const noexcept override { return 1; }

  // IPluginV3OneRuntime
  int32_t onShapeChange(nvinfer1::PluginTensorDesc const* in, int32_t nbInputs,
                        nvinfer1::PluginTensorDesc const* out,
                        int32_t nbOutputs) noexcept override;
  int32_t enqueue(nvinfer1::PluginTensorDesc const* inputDesc,
                  nvinfer1::PluginTensorDesc const* outputDesc, void const* const* inputs,
                  void* const* outputs, void* workspace, cudaStream_t stream) noexcept override;
  nvinfer1::IPluginV3* attachToContext(
      nvinfer1::IPluginResourceContext* context) noexcept override;
  nvinfer1::PluginFieldCollection const* getFieldsToSerialize() noexcept override;

 private:
  Attributes attrs_;
  nvinfer1::IGpuAllocator* allocator_ = nullptr;  // the execution context's
  std::vector<nvinfer1::PluginField> fields_;     // getFieldsToSerialize's storage
  nvinfer1::PluginFieldCollection field_collection_{};
};

class RasterizePluginCreator final : public nvinfer1::IPluginCreatorV3One {
 public:
  RasterizePluginCreator();
  nvinfer1::IPluginV3* createPlugin(nvinfer1::AsciiChar const* name,
                                    nvinfer1::PluginFieldCollection const* fc,
                                    nvinfer1::TensorRTPhase phase) noexcept override;
  nvinfer1::PluginFieldCollection const* getFieldNames() noexcept override;
  nvinfer1::AsciiChar const* getPluginName() const noexcept override { return kPluginName; }
  nvinfer1::AsciiChar const* getPluginVersion() const noexcept override {
    return kPluginVersion;
  }
  nvinfer1::AsciiChar const* getPluginNamespace() const noexcept override {
    return kPluginNamespace;
  }

 private:
  std::vector<nvinfer1::PluginField> field_names_;
  nvinfer1::PluginFieldCollection field_collection_{};
};

}  // namespace tensorrt
}  // namespace gaussian_lss

extern "C" {
// The entry points of a TensorRT plugin library (IPluginRegistry::loadLibrary).
__attribute__((visibility("default"))) void setLoggerFinder(nvinfer1::ILoggerFinder* finder);
__attribute__((visibility("default"))) nvinfer1::IPluginCreatorInterface* const* getCreators(
    int32_t& nbCreators);
}
