// The contact angle barrier of metarobo/effects/contact.py for one pair: with d_theta = theta_a -
// theta_b, the void angles are void1 + d_theta and void2 - d_theta; per angle with x = min((angle -
// c) / w, 0), xc = max(x, x_min): dE/dangle = k w / 4 (1/(xc-1)^2 - 1/(xc+1)^2) = k w xc / (xc^2 - 1)^2,
// exactly 0 for an open void, continued linearly below x_min.
#pragma once

namespace metarobo_contact {

// dE/dtheta_a (N mm) of a pair: k (N mm/rad), cutoff c and width w = c - minimum angle (rad)
template <typename T>
inline T torque(T dth, T void1, T void2, T k, T c, T width, T inv_width, T x_min) {
  T x1 = (void1 + dth - c) * inv_width, x2 = (void2 - dth - c) * inv_width;
  x1 = x1 < T(0) ? x1 : T(0);
  x2 = x2 < T(0) ? x2 : T(0);
  x1 = x1 > x_min ? x1 : x_min;
  x2 = x2 > x_min ? x2 : x_min;
  const T u1 = x1 * x1 - T(1), u2 = x2 * x2 - T(1);
  const T s1 = u1 * u1, s2 = u2 * u2;
  return k * width * (x1 * s2 - x2 * s1) / (s1 * s2);  // one division for both angles
}

}  // namespace metarobo_contact
