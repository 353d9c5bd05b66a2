// MuJoCo's C batch (mjbatch.h) stepped from inside an XLA program, for the native engine.
//
// `native_compiled_engine.py` runs a whole rollout as one compiled program: a scan whose body
// computes the control step in JAX and advances the physics through the XLA FFI handler
// `imogic_native_step` below, so that no Python runs between control steps. The Python side
// (`native_kernel.py`) builds this file into a shared library on first use, makes a `Kernel`
// (one mjBatch of `nsim` simulations on MuJoCo's thread pool) through the C functions, resets it
// before each rollout, and passes the Kernel's address to the handlers as two uint32 words (an
// operand, not an attribute: the compiled program does not depend on where the Kernel lives, so
// JAX's compilation cache serves every process).
//
// A handler writes the fields the readings need (`names`, given at creation, in that order),
// converted to the program's float type, side by side per simulation: (nsim, total). The
// stepping follows `native_engine.NativeLoopRollout` exactly: only the simulations still alive
// are stepped, by `nstep` calls of mj_step and the forward stages up to mjSTAGE_VEL at the new
// state; a simulation whose call failed, or whose warning counters rose since the reset, is no
// longer alive.

#include <mujoco/mjbatch.h>
#include <mujoco/mujoco.h>

#include <cstdint>
#include <cstdio>
#include <cstring>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

struct Field {        // one mjData field of every simulation
  const mjtNum* data;  // simulation 0's values; simulation i's at data + i * stride
  int size;            // values per simulation
  int stride;
};

struct Kernel {
  mjBatch* batch = nullptr;
  int nsim = 0, nq = 0, nu = 0, nstep = 1, nstate = 0, total = 0;
  mjtNum* qpos = nullptr;  // in the state rows
  mjtNum* ctrl = nullptr;
  std::vector<Field> fields;
  std::vector<int> warnings_at_reset;  // (nsim, mjNWARNING) counts
  std::vector<int> ids;                // the simulations a step advances
};

template <typename T>
void WriteFields(const Kernel& k, T* out) {
  for (int sim = 0; sim < k.nsim; sim++) {
    for (const Field& field : k.fields) {
      const mjtNum* values = field.data + static_cast<size_t>(sim) * field.stride;
      for (int i = 0; i < field.size; i++) *out++ = static_cast<T>(values[i]);
    }
  }
}

ffi::Error WriteFieldsAs(const Kernel& k, ffi::Result<ffi::AnyBuffer>& fields) {
  if (fields->element_count() != static_cast<size_t>(k.nsim) * k.total) {
    return ffi::Error::InvalidArgument("the fields' output does not have (nsim, total) elements");
  }
  switch (fields->element_type()) {
    case ffi::DataType::F32: WriteFields(k, fields->typed_data<float>()); break;
    case ffi::DataType::F64: WriteFields(k, fields->typed_data<double>()); break;
    default: return ffi::Error::InvalidArgument("the fields' output must be float32 or float64");
  }
  return ffi::Error::Success();
}

Kernel& KernelAt(ffi::Buffer<ffi::U32> address) {
  const uint32_t* words = address.typed_data();
  return *reinterpret_cast<Kernel*>(static_cast<uintptr_t>(words[0]) | (static_cast<uintptr_t>(words[1]) << 32));
}

bool WarningsRose(const Kernel& k, const mjWarningStat* warnings, int sim) {
  for (int i = 0; i < mjNWARNING; i++) {
    if (warnings[sim * mjNWARNING + i].number != k.warnings_at_reset[sim * mjNWARNING + i]) return true;
  }
  return false;
}

// The fields at the state of the last reset; every simulation alive.
ffi::Error Read(ffi::Buffer<ffi::U32> address, ffi::Result<ffi::AnyBuffer> fields,
                ffi::Result<ffi::Buffer<ffi::PRED>> alive) {
  Kernel& k = KernelAt(address);
  for (int sim = 0; sim < k.nsim; sim++) alive->typed_data()[sim] = true;
  return WriteFieldsAs(k, fields);
}

// One control step of the alive simulations under ctrl (nsim, nu); the fields and who is alive.
ffi::Error Step(ffi::Buffer<ffi::U32> address, ffi::AnyBuffer ctrl, ffi::Buffer<ffi::PRED> alive_before,
                ffi::Result<ffi::AnyBuffer> fields, ffi::Result<ffi::Buffer<ffi::PRED>> alive_after) {
  Kernel& k = KernelAt(address);
  if (ctrl.element_count() != static_cast<size_t>(k.nsim) * k.nu) {
    return ffi::Error::InvalidArgument("ctrl does not have (nsim, nu) elements");
  }
  const bool f32 = ctrl.element_type() == ffi::DataType::F32;
  if (!f32 && ctrl.element_type() != ffi::DataType::F64) {
    return ffi::Error::InvalidArgument("ctrl must be float32 or float64");
  }
  const bool* alive = alive_before.typed_data();
  k.ids.clear();
  for (int sim = 0; sim < k.nsim; sim++) {
    if (!alive[sim]) continue;  // a diverged simulation is no longer stepped
    k.ids.push_back(sim);
    mjtNum* row = k.ctrl + static_cast<size_t>(sim) * k.nstate;
    for (int i = 0; i < k.nu; i++) {
      const size_t at = static_cast<size_t>(sim) * k.nu + i;
      row[i] = f32 ? ctrl.typed_data<float>()[at] : ctrl.typed_data<double>()[at];
    }
  }
  const int nid = static_cast<int>(k.ids.size());
  if (nid) mjb_step(k.batch, nid == k.nsim ? nullptr : k.ids.data(), nid, k.nstep, mjSTAGE_VEL);
  const int* status = mjb_status(k.batch);
  const mjWarningStat* warnings = mjb_warning(k.batch);
  for (int sim = 0; sim < k.nsim; sim++) {
    alive_after->typed_data()[sim] = alive[sim] && status[sim] == 0 && !WarningsRose(k, warnings, sim);
  }
  return WriteFieldsAs(k, fields);
}

}  // namespace

extern "C" {

// A Kernel of nsim simulations of a copy of m on nthread threads, stepping nstep physics steps
// per control step and writing the fields `names`; NULL and a message in error on failure.
void* imogic_native_create(const mjModel* m, int nsim, int nthread, int nstep, const char* const* names,
                           int nname, char* error, int error_size) {
  mjBatchConfig config;
  mjb_defaultConfig(&config);
  config.nthread = nthread;
  config.persistent = 0;  // as mujoco.batch.Batch's default, which the loop engine uses
  mjBatch* batch = mjb_makeBatch(m, nsim, &config, error, error_size);
  if (!batch) return nullptr;
  auto* k = new Kernel();
  k->batch = batch;
  k->nsim = nsim;
  k->nq = static_cast<int>(m->nq);
  k->nu = static_cast<int>(m->nu);
  k->nstep = nstep;
  k->nstate = mjb_nstate(batch);
  k->qpos = mjb_stateComponent(batch, mjSTATE_QPOS, nullptr);
  k->ctrl = mjb_stateComponent(batch, mjSTATE_CTRL, nullptr);
  for (int n = 0; n < nname; n++) {
    Field field{};
    if (!std::strcmp(names[n], "qpos")) {
      field = {k->qpos, k->nq, k->nstate};
    } else if (!std::strcmp(names[n], "qvel")) {
      field = {mjb_stateComponent(batch, mjSTATE_QVEL, nullptr), static_cast<int>(m->nv), k->nstate};
    } else {  // a derived field, copied out of the thread's mjData after every call
      int size = 0, element_size = 0;
      field.data = static_cast<const mjtNum*>(mjb_output(batch, names[n], &size, &element_size));
      if (!field.data || element_size != static_cast<int>(sizeof(mjtNum))) {
        std::snprintf(error, error_size, "mjData has no mjtNum field %s", names[n]);
        mjb_deleteBatch(batch);
        delete k;
        return nullptr;
      }
      field.size = field.stride = size;
    }
    k->fields.push_back(field);
    k->total += field.size;
  }
  k->warnings_at_reset.assign(static_cast<size_t>(nsim) * mjNWARNING, 0);
  return k;
}

void imogic_native_destroy(void* kernel) {
  auto* k = static_cast<Kernel*>(kernel);
  mjb_deleteBatch(k->batch);
  delete k;
}

// Values per simulation in the fields' output.
int imogic_native_total(const void* kernel) { return static_cast<const Kernel*>(kernel)->total; }

// Resets every simulation to qpos (nsim, nq) at rest and computes the stages up to mjSTAGE_VEL;
// returns the number of simulations that failed (their messages: imogic_native_error).
int imogic_native_reset(void* kernel, const double* qpos) {
  auto* k = static_cast<Kernel*>(kernel);
  mjb_reset(k->batch, nullptr, k->nsim, nullptr, mjSTAGE_NONE);
  for (int sim = 0; sim < k->nsim; sim++) {
    for (int i = 0; i < k->nq; i++) k->qpos[static_cast<size_t>(sim) * k->nstate + i] = qpos[sim * k->nq + i];
  }
  const int failed = mjb_forward(k->batch, nullptr, k->nsim, mjSTAGE_VEL);
  const mjWarningStat* warnings = mjb_warning(k->batch);
  for (int i = 0; i < k->nsim * mjNWARNING; i++) k->warnings_at_reset[i] = warnings[i].number;
  return failed;
}

// The status of simulation sim's last call: nonzero if it failed.
int imogic_native_status(const void* kernel, int sim) {
  return mjb_status(static_cast<const Kernel*>(kernel)->batch)[sim];
}

const char* imogic_native_error(void* kernel, int sim) { return mjb_error(static_cast<Kernel*>(kernel)->batch, sim); }

}  // extern "C"

XLA_FFI_DEFINE_HANDLER_SYMBOL(imogic_native_read, Read,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::U32>>()  // the Kernel's address
                                  .Ret<ffi::AnyBuffer>()         // fields (nsim, total)
                                  .Ret<ffi::Buffer<ffi::PRED>>());  // alive (nsim,)

XLA_FFI_DEFINE_HANDLER_SYMBOL(imogic_native_step, Step,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::U32>>()   // the Kernel's address
                                  .Arg<ffi::AnyBuffer>()          // ctrl (nsim, nu)
                                  .Arg<ffi::Buffer<ffi::PRED>>()  // alive before the step (nsim,)
                                  .Ret<ffi::AnyBuffer>()          // fields (nsim, total)
                                  .Ret<ffi::Buffer<ffi::PRED>>());  // alive after it (nsim,)
