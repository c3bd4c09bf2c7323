// Draco coding of triangle meshes with vertex colours, quantised on a
// world-aligned lattice.
//
// Every vertex is snapped to the nearest point of the lattice step * Z^3
// (world coordinates; the same lattice for every block of every map), and
// Draco's explicit quantisation is given an origin that is itself a lattice
// point (the mesh's lowest lattice corner) and a range of (2^bits - 1) steps.
// Draco then stores exactly the integer lattice offsets, and DecodeMesh snaps
// Draco's dequantised floats back onto the lattice. Two blocks that share a
// border vertex therefore decode it to bit-identical coordinates: no cracks
// between independently coded blocks.
//
// The stream is a plain Draco mesh (positions: POSITION, float x 3; colours:
// COLOR, uint8 x 3), so any Draco decoder (draco3d, three.js) reads it; such
// a decoder gets the lattice points up to float rounding.
//
// Precision: positions are stored within step / 2. Coordinates should stay
// below about 2^21 steps from the origin (80 m at 1 cm / 256), where float
// spacing is still far below a step.
#pragma once

#include <cstddef>
#include <string>

#include "tandem/common/mesh.h"
#include "tandem/common/status.h"

namespace tandem::mesh {

/// Lattice steps per voxel used by the service: 1/256 voxel (0.04 mm at
/// 1 cm voxels), well below the TSDF's own accuracy.
constexpr int kDefaultStepsPerVoxel = 256;

struct MeshCodecOptions {
  /// Lattice step in world units (metres or VO scale), > 0.
  double step = 0.01 / kDefaultStepsPerVoxel;
  /// Draco speed settings, 0 (smallest) .. 10 (fastest); 10 disables the
  /// Edgebreaker connectivity coder. 7/7: on the service's block meshes
  /// (tandem_bench_mesh_codec, 8 keyframes at 1 cm) faster to encode (0.87x)
  /// and decode (0.74x) than Draco's default 5/5 and smaller too (3.29 vs
  /// 3.36 bytes per triangle); 10/10 encodes in 0.77x but takes 6.2 bytes.
  int encoding_speed = 7;
  int decoding_speed = 7;

  Status Validate() const;
};

/// The options for a map of the given voxel size.
MeshCodecOptions CodecOptionsForVoxel(double voxel_size, int steps_per_voxel = kDefaultStepsPerVoxel);

/// Draco bytes of the mesh. Triangles with two corners on one lattice point
/// are dropped; a mesh left without triangles encodes to an empty string
/// (the wire's "block deleted"). Fails on an invalid mesh or one whose
/// extent needs more than 30 bits of lattice steps.
StatusOr<std::string> EncodeMesh(const TriangleMesh& mesh, const MeshCodecOptions& options);

/// Decodes Draco bytes made by EncodeMesh with the same step. Empty bytes give
/// an empty mesh; anything that is not a valid Draco triangle mesh gives
/// DataLoss (never a crash). Vertices are snapped back onto the lattice;
/// colours are empty when the stream has none. Draco reorders vertices and
/// triangles.
StatusOr<TriangleMesh> DecodeMesh(const std::string& bytes, const MeshCodecOptions& options);

/// The lattice point nearest to a coordinate (what the encoder stores).
float SnapToLattice(float value, double step);

}  // namespace tandem::mesh
