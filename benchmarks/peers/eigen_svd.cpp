// Eigen's JacobiSVD on N random 3x3 / 2x2 matrices, OpenMP over items: the C++ peer of
// benchmarks/bench_peers.py. Prints "case ns_per_item worst_relative_reconstruction".
#include <Eigen/Dense>
#include <Eigen/SVD>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <random>
#include <vector>

template <typename T, int N>
void run(const char* name, long count) {
    using M = Eigen::Matrix<T, N, N>;
    std::vector<M, Eigen::aligned_allocator<M>> a(count), u(count), v(count);
    std::vector<Eigen::Matrix<T, N, 1>, Eigen::aligned_allocator<Eigen::Matrix<T, N, 1>>> s(count);
    std::mt19937 gen(0);
    std::normal_distribution<double> dist;
    for (auto& m : a)
        for (int i = 0; i < N * N; ++i) m.data()[i] = T(dist(gen));
    auto t0 = std::chrono::steady_clock::now();
#pragma omp parallel for schedule(static)
    for (long k = 0; k < count; ++k) {
        Eigen::JacobiSVD<M> svd(a[k], Eigen::ComputeFullU | Eigen::ComputeFullV);
        u[k] = svd.matrixU();
        s[k] = svd.singularValues();
        v[k] = svd.matrixV();
    }
    double t = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    double worst = 0;
    for (long k = 0; k < count; ++k) {
        Eigen::Matrix<double, N, N> rec =
            (u[k] * s[k].asDiagonal() * v[k].transpose()).template cast<double>();
        double e = (rec - a[k].template cast<double>()).norm() / a[k].template cast<double>().norm();
        if (e > worst) worst = e;
    }
    std::printf("%s %.1f %.2e\n", name, t / count * 1e9, worst);
}

int main(int argc, char** argv) {
    long count = argc > 1 ? std::atol(argv[1]) : 1000000;
    run<float, 3>("3x3_float32", count);
    run<double, 3>("3x3_float64", count);
    run<float, 2>("2x2_float32", count);
    run<double, 2>("2x2_float64", count);
}
