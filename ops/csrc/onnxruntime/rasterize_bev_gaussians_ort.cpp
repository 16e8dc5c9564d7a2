// ONNX Runtime custom op gaussian_lss::RasterizeBEVGaussians (the node that
// gaussianlss_ops.onnx exports), run by the splatting op's own C++ CPU kernel.
//
// Built into its own shared library, gaussianlss_ops/_onnxruntime*.so (setup.py, only when
// ONNX Runtime's C API header is present: tools/deployment/fetch_onnxruntime_headers.py puts
// it in a cache folder). ONNX Runtime loads it with
// SessionOptions.register_custom_ops_library(path), which calls RegisterCustomOps below.
//
// Only ONNX Runtime's C API is used (OrtApi, OrtCustomOp), requested at kOrtApiVersion, which
// every ONNX Runtime from 1.16 provides (KernelComputeV2, CreateKernelV2: API 16), so the
// library works with the locked onnxruntime (1.24) and any newer one, whatever version the
// header describes.
//
// The kernel is not compiled in here: the library looks up the torch op
// gaussian_lss::rasterize_bev_gaussians_forward in the c10 dispatcher at run time and calls
// it, so the node runs exactly the code (the same binary) that torch runs. That needs, in
// the process: libtorch (DT_NEEDED here, resolved from the torch already imported, or through
// the rpath to torch/lib) and the op's library ops/_C*.so loaded (it registers the op);
// gaussianlss_ops.onnx.custom_ops_library() loads it before handing out this library's path.
// Inputs are wrapped as CPU tensors without a copy (at::from_blob over ONNX Runtime's
// buffers); the kernel allocates its output, which is copied once into ONNX Runtime's.
// Threads: the kernel parallelises with torch's intra-op threads (torch.set_num_threads).
#include <ATen/ATen.h>
#include <ATen/core/dispatch/Dispatcher.h>
#include <c10/core/InferenceMode.h>
#include <c10/util/Exception.h>

#include <onnxruntime_c_api.h>

#include <cmath>
#include <cstring>
#include <exception>
#include <mutex>
#include <string>
#include <tuple>
#include <vector>

#include "../rasterize_bev_gaussians_constants.h"

namespace {

constexpr uint32_t kOrtApiVersion = 16;
constexpr const char* kDomain = "gaussian_lss";
constexpr const char* kOpType = "RasterizeBEVGaussians";
constexpr const char* kTorchOp = "gaussian_lss::rasterize_bev_gaussians_forward";
constexpr size_t kNumInputs = 6;  // the sixth, batch_size, is optional

const OrtApi* g_api = nullptr;

// (out, final_T, n_contrib, tile_offsets, flatten_ids, row_spans); the node keeps only out.
using ForwardFn =
    std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor>(
    const at::Tensor&, const at::Tensor&, const at::Tensor&, const at::Tensor&,
    const at::Tensor&, int64_t, int64_t, int64_t, c10::string_view);

// The torch op, looked up once (it must have been registered by ops/_C*.so).
const c10::TypedOperatorHandle<ForwardFn>* torch_forward(std::string* error) {
  static std::mutex mu;
  static c10::optional<c10::TypedOperatorHandle<ForwardFn>> op;
  std::lock_guard<std::mutex> lock(mu);
  if (!op) {
    auto handle = c10::Dispatcher::singleton().findSchema({kTorchOp, ""});
    if (!handle) {
      *error = std::string(kDomain) + "::" + kOpType + ": the torch op " + kTorchOp +
               " is not registered in this process; load the op's library ops/_C*.so first "
               "(in Python: gaussianlss_ops.onnx.custom_ops_library() does, or "
               "gaussianlss_ops._extension.ensure_loaded())";
      return nullptr;
    }
    op = handle->typed<ForwardFn>();
  }
  return &*op;
}

OrtStatus* make_status(OrtErrorCode code, const std::string& msg) {
  return g_api->CreateStatus(code, msg.c_str());
}

#define GLSS_ORT_TRY(expr)                    \
  do {                                        \
    OrtStatus* glss_status_ = (expr);         \
    if (glss_status_) return glss_status_;    \
  } while (0)

struct Kernel {
  int64_t channels = 0, batch_size = 0, height = 0, width = 0;
  std::string blend;
};

OrtStatus* attribute_int(const OrtKernelInfo* info, const char* name, int64_t* out) {
  OrtStatus* st = g_api->KernelInfoGetAttribute_int64(info, name, out);
  if (st) {
    g_api->ReleaseStatus(st);
    return make_status(ORT_INVALID_ARGUMENT, std::string(kOpType) + ": attribute '" + name +
                                                 "' (int) is missing");
  }
  return nullptr;
}

// A threshold attribute, if present, must be the kernel's value (they are fixed there).
OrtStatus* check_threshold(const OrtKernelInfo* info, const char* name, double expected) {
  float v = 0.f;
  OrtStatus* st = g_api->KernelInfoGetAttribute_float(info, name, &v);
  if (st) {  // absent: the kernel's value
    g_api->ReleaseStatus(st);
    return nullptr;
  }
  if (std::abs(static_cast<double>(v) - expected) > 1e-6 * std::abs(expected)) {
    return make_status(ORT_INVALID_ARGUMENT,
                       std::string(kOpType) + ": attribute " + name + " = " +
                           std::to_string(v) + ", but the kernel fixes it at " +
                           std::to_string(expected));
  }
  return nullptr;
}

OrtStatus* ORT_API_CALL create_kernel(const OrtCustomOp*, const OrtApi*, const OrtKernelInfo* info,
                                      void** kernel) noexcept {
  auto k = std::make_unique<Kernel>();
  GLSS_ORT_TRY(attribute_int(info, "channels", &k->channels));
  GLSS_ORT_TRY(attribute_int(info, "batch_size", &k->batch_size));
  GLSS_ORT_TRY(attribute_int(info, "height", &k->height));
  GLSS_ORT_TRY(attribute_int(info, "width", &k->width));
  size_t size = 0;
  OrtStatus* st = g_api->KernelInfoGetAttribute_string(info, "blend", nullptr, &size);
  if (st) {
    g_api->ReleaseStatus(st);
    return make_status(ORT_INVALID_ARGUMENT, std::string(kOpType) +
                                                 ": attribute 'blend' (string) is missing");
  }
  std::vector<char> buf(size + 1, '\0');
  GLSS_ORT_TRY(g_api->KernelInfoGetAttribute_string(info, "blend", buf.data(), &size));
  k->blend = std::string(buf.data());
  GLSS_ORT_TRY(check_threshold(info, "min_alpha", gaussian_lss::kMinAlpha));
  GLSS_ORT_TRY(check_threshold(info, "max_alpha", gaussian_lss::kMaxAlpha));
  GLSS_ORT_TRY(check_threshold(info, "min_transmittance", gaussian_lss::kMinTransmittance));
  GLSS_ORT_TRY(check_threshold(info, "footprint_sigmas", gaussian_lss::kFootprintSigmas));
  *kernel = k.release();
  return nullptr;
}

// An ONNX Runtime input as a CPU tensor over its buffer (no copy).
OrtStatus* wrap_input(OrtKernelContext* ctx, size_t index, at::ScalarType dtype,
                      ONNXTensorElementDataType want, const char* name, at::Tensor* out,
                      bool* present) {
  const OrtValue* value = nullptr;
  GLSS_ORT_TRY(g_api->KernelContext_GetInput(ctx, index, &value));
  *present = value != nullptr;
  if (!value) return nullptr;
  OrtTensorTypeAndShapeInfo* info = nullptr;
  GLSS_ORT_TRY(g_api->GetTensorTypeAndShape(value, &info));
  ONNXTensorElementDataType type = ONNX_TENSOR_ELEMENT_DATA_TYPE_UNDEFINED;
  size_t ndim = 0;
  OrtStatus* st = g_api->GetTensorElementType(info, &type);
  if (!st) st = g_api->GetDimensionsCount(info, &ndim);
  std::vector<int64_t> dims(ndim);
  if (!st && ndim) st = g_api->GetDimensions(info, dims.data(), ndim);
  g_api->ReleaseTensorTypeAndShapeInfo(info);
  if (st) return st;
  if (type != want) {
    return make_status(ORT_INVALID_ARGUMENT, std::string(kOpType) + ": input " + name +
                                                 " has element type " + std::to_string(type) +
                                                 ", expected " + std::to_string(want));
  }
  void* data = nullptr;
  GLSS_ORT_TRY(g_api->GetTensorMutableData(const_cast<OrtValue*>(value), &data));
  int64_t numel = 1;
  for (int64_t d : dims) numel *= d;
  static float empty_storage[1];
  *out = at::from_blob(numel ? data : empty_storage, dims, at::TensorOptions().dtype(dtype));
  return nullptr;
}

OrtStatus* ORT_API_CALL compute(void* kernel_ptr, OrtKernelContext* ctx) noexcept {
  const Kernel& k = *static_cast<const Kernel*>(kernel_ptr);
  try {
    std::string error;
    const auto* op = torch_forward(&error);
    if (!op) return make_status(ORT_FAIL, error);
    size_t n_inputs = 0;
    GLSS_ORT_TRY(g_api->KernelContext_GetInputCount(ctx, &n_inputs));
    static const char* names[kNumInputs] = {"means", "covs", "features", "opacities",
                                            "batch_ids", "batch_size"};
    at::Tensor t[kNumInputs];
    bool present[kNumInputs] = {false, false, false, false, false, false};
    for (size_t i = 0; i < 5; ++i) {
      const bool is_id = i == 4;
      GLSS_ORT_TRY(wrap_input(ctx, i, is_id ? at::kLong : at::kFloat,
                              is_id ? ONNX_TENSOR_ELEMENT_DATA_TYPE_INT64
                                    : ONNX_TENSOR_ELEMENT_DATA_TYPE_FLOAT,
                              names[i], &t[i], &present[i]));
      if (!present[i])
        return make_status(ORT_INVALID_ARGUMENT,
                           std::string(kOpType) + ": input " + names[i] + " is missing");
    }
    int64_t batch = k.batch_size;
    if (n_inputs > 5) {
      GLSS_ORT_TRY(wrap_input(ctx, 5, at::kLong, ONNX_TENSOR_ELEMENT_DATA_TYPE_INT64,
                              names[5], &t[5], &present[5]));
      if (present[5]) {
        if (t[5].numel() != 1)
          return make_status(ORT_INVALID_ARGUMENT, std::string(kOpType) +
                                                       ": input batch_size must hold one "
                                                       "int64, got " +
                                                       std::to_string(t[5].numel()));
        batch = t[5].reshape({}).item<int64_t>();
      }
    }
    if (t[2].dim() == 2 && t[2].size(1) != k.channels)
      return make_status(ORT_INVALID_ARGUMENT,
                         std::string(kOpType) + ": features have " +
                             std::to_string(t[2].size(1)) + " channels, the node's attribute "
                             "channels is " + std::to_string(k.channels));
    at::Tensor out;
    {
      c10::InferenceMode guard;
      out = std::get<0>(op->call(t[0], t[1], t[2], t[3], t[4], batch, k.height, k.width,
                                 c10::string_view(k.blend)))
                .contiguous();
    }
    const std::vector<int64_t> shape(out.sizes().begin(), out.sizes().end());
    OrtValue* result = nullptr;
    GLSS_ORT_TRY(g_api->KernelContext_GetOutput(ctx, 0, shape.data(), shape.size(), &result));
    void* dst = nullptr;
    GLSS_ORT_TRY(g_api->GetTensorMutableData(result, &dst));
    if (out.numel()) std::memcpy(dst, out.data_ptr(), out.numel() * out.element_size());
    return nullptr;
  } catch (const c10::ValueError& e) {
    return make_status(ORT_INVALID_ARGUMENT, e.what_without_backtrace());
  } catch (const c10::TypeError& e) {
    return make_status(ORT_INVALID_ARGUMENT, e.what_without_backtrace());
  } catch (const c10::Error& e) {
    return make_status(ORT_FAIL, e.what_without_backtrace());
  } catch (const std::exception& e) {
    return make_status(ORT_FAIL, e.what());
  }
}

void ORT_API_CALL destroy_kernel(void* kernel) noexcept { delete static_cast<Kernel*>(kernel); }

const char* ORT_API_CALL op_name(const OrtCustomOp*) noexcept { return kOpType; }
const char* ORT_API_CALL op_provider(const OrtCustomOp*) noexcept {
  return "CPUExecutionProvider";
}
size_t ORT_API_CALL input_count(const OrtCustomOp*) noexcept { return kNumInputs; }
size_t ORT_API_CALL output_count(const OrtCustomOp*) noexcept { return 1; }
ONNXTensorElementDataType ORT_API_CALL input_type(const OrtCustomOp*, size_t i) noexcept {
  return i >= 4 ? ONNX_TENSOR_ELEMENT_DATA_TYPE_INT64 : ONNX_TENSOR_ELEMENT_DATA_TYPE_FLOAT;
}
ONNXTensorElementDataType ORT_API_CALL output_type(const OrtCustomOp*, size_t) noexcept {
  return ONNX_TENSOR_ELEMENT_DATA_TYPE_FLOAT;
}
OrtCustomOpInputOutputCharacteristic ORT_API_CALL input_characteristic(const OrtCustomOp*,
                                                                       size_t i) noexcept {
  return i == kNumInputs - 1 ? INPUT_OUTPUT_OPTIONAL : INPUT_OUTPUT_REQUIRED;
}
OrtCustomOpInputOutputCharacteristic ORT_API_CALL output_characteristic(const OrtCustomOp*,
                                                                        size_t) noexcept {
  return INPUT_OUTPUT_REQUIRED;
}
OrtMemType ORT_API_CALL input_memory_type(const OrtCustomOp*, size_t) noexcept {
  return OrtMemTypeDefault;
}

OrtCustomOp make_op() {
  OrtCustomOp op;
  std::memset(&op, 0, sizeof(op));  // fields past kOrtApiVersion stay null (and unread)
  op.version = kOrtApiVersion;
  op.GetName = op_name;
  op.GetExecutionProviderType = op_provider;
  op.GetInputType = input_type;
  op.GetInputTypeCount = input_count;
  op.GetOutputType = output_type;
  op.GetOutputTypeCount = output_count;
  op.KernelDestroy = destroy_kernel;
  op.GetInputCharacteristic = input_characteristic;
  op.GetOutputCharacteristic = output_characteristic;
  op.GetInputMemoryType = input_memory_type;
  op.CreateKernelV2 = create_kernel;
  op.KernelComputeV2 = compute;
  return op;
}

}  // namespace

extern "C" {

// The entry point register_custom_ops_library calls.
__attribute__((visibility("default"))) OrtStatus* ORT_API_CALL
RegisterCustomOps(OrtSessionOptions* options, const OrtApiBase* api_base) {
  const OrtApi* api = api_base->GetApi(kOrtApiVersion);
  if (!api) {
    // an ONNX Runtime older than 1.16: answer through the oldest API every version has
    const OrtApi* v1 = api_base->GetApi(1);
    const std::string msg = std::string("gaussian_lss custom ops need ONNX Runtime >= 1.16 "
                                        "(C API version ") +
                            std::to_string(kOrtApiVersion) + "), this is " +
                            api_base->GetVersionString();
    return v1 ? v1->CreateStatus(ORT_FAIL, msg.c_str()) : nullptr;
  }
  g_api = api;
  std::string error;
  if (!torch_forward(&error)) return make_status(ORT_FAIL, error);
  // One domain and op for the process (ONNX Runtime keeps pointers to both).
  static OrtCustomOp op = make_op();
  static OrtCustomOpDomain* domain = nullptr;
  static std::mutex mu;
  std::lock_guard<std::mutex> lock(mu);
  if (!domain) {
    GLSS_ORT_TRY(api->CreateCustomOpDomain(kDomain, &domain));
    OrtStatus* st = api->CustomOpDomain_Add(domain, &op);
    if (st) {
      api->ReleaseCustomOpDomain(domain);
      domain = nullptr;
      return st;
    }
  }
  return api->AddCustomOpDomain(options, domain);
}

}  // extern "C"
