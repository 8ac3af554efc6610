// Eigen's JacobiSVD on N random 3x3 / 2x2 matrices, the polar rotation U V^T from it, and
// Eigen::umeyama on 10^4 pairs of 100 points, OpenMP over items: the C++ peer of
// benchmarks/bench_peers.py. Prints "case ns_per_item worst_error" (SVD: relative
// reconstruction; polar: |R - R_f64|_F; umeyama: |R - R_true|_F).
#include <Eigen/Dense>
#include <Eigen/Geometry>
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

// R of the polar decomposition A = R S from JacobiSVD, det R = +1 (sign on the last column).
template <typename T>
Eigen::Matrix<T, 3, 3> polar_rotation(const Eigen::Matrix<T, 3, 3>& a) {
    Eigen::JacobiSVD<Eigen::Matrix<T, 3, 3>> svd(a, Eigen::ComputeFullU | Eigen::ComputeFullV);
    Eigen::Matrix<T, 3, 3> u = svd.matrixU();
    if ((u * svd.matrixV().transpose()).determinant() < 0) u.col(2) = -u.col(2);
    return u * svd.matrixV().transpose();
}

void run_polar(long count) {
    using M = Eigen::Matrix3f;
    std::vector<M, Eigen::aligned_allocator<M>> a(count), r(count);
    std::mt19937 gen(1);
    std::normal_distribution<double> dist;
    for (auto& m : a)
        for (int i = 0; i < 9; ++i) m.data()[i] = float(dist(gen));
    auto t0 = std::chrono::steady_clock::now();
#pragma omp parallel for schedule(static)
    for (long k = 0; k < count; ++k) r[k] = polar_rotation<float>(a[k]);
    double t = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    double worst = 0;
    for (long k = 0; k < count; ++k) {
        Eigen::Matrix3d ref = polar_rotation<double>(a[k].cast<double>());
        double e = (r[k].cast<double>() - ref).norm();
        if (e > worst) worst = e;
    }
    std::printf("3x3_polar_float32 %.1f %.2e\n", t / count * 1e9, worst);
}

void run_umeyama(long pairs) {
    const int n = 100;
    using P = Eigen::Matrix<double, 3, Eigen::Dynamic>;
    std::vector<P> src(pairs), dst(pairs);
    std::vector<Eigen::Matrix3d> truth(pairs), got(pairs);
    std::mt19937 gen(2);
    std::normal_distribution<double> dist;
    for (long k = 0; k < pairs; ++k) {
        src[k].resize(3, n);
        for (int i = 0; i < 3 * n; ++i) src[k].data()[i] = dist(gen);
        Eigen::Quaterniond q(dist(gen), dist(gen), dist(gen), dist(gen));
        truth[k] = q.normalized().toRotationMatrix();
        dst[k] = (truth[k] * src[k]).colwise() + Eigen::Vector3d(dist(gen), dist(gen), dist(gen));
    }
    auto t0 = std::chrono::steady_clock::now();
#pragma omp parallel for schedule(static)
    for (long k = 0; k < pairs; ++k)
        got[k] = Eigen::umeyama(src[k], dst[k], false).topLeftCorner<3, 3>();
    double t = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    double worst = 0;
    for (long k = 0; k < pairs; ++k) worst = std::max(worst, (got[k] - truth[k]).norm());
    std::printf("align_float64 %.1f %.2e\n", t / pairs * 1e9, worst);
}

int main(int argc, char** argv) {
    long count = argc > 1 ? std::atol(argv[1]) : 1000000;
    run<float, 3>("3x3_float32", count);
    run<double, 3>("3x3_float64", count);
    run<float, 2>("2x2_float32", count);
    run<double, 2>("2x2_float64", count);
    run_polar(count);
    run_umeyama(10000);
}
