// Designs weights with a prescribed Perron vector on a 3-agent ring and checks W v = lambda v.
#include <cmath>
#include <cstdio>
#include <vector>

#include "perron/perron_root.hpp"
#include "perron/weights.hpp"

int main() {
  using namespace perron;
  const Graph g =
      Graph::from_links({"a", "b", "c"}, std::vector<Link>{{0, 1}, {1, 2}, {2, 0}, {0, 2}});
  const std::vector<double> v{1.0, 2.0, 3.0};
  const double rho = perron_root(g).root;
  const WeightDesign d = design_weights(g, v, rho);
  std::printf("rho(Z) = %.6f, max residual = %.3g, perron root of W = %.6f\n", rho,
              d.certificate.max_residual, d.certificate.perron_root);
  return d.certificate.max_residual < 1e-12 && std::abs(d.certificate.perron_root - rho) < 1e-9 ? 0
                                                                                                : 1;
}
