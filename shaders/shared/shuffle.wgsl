// An epoch's sample order without a stored permutation: a keyed bijection of
// [0, n) computed from (key, position) alone, so every engine and every split
// of the work into workgroups draws the same order and nothing is uploaded
// but the key. Four Feistel rounds of pcg_hash permute the 2^bits indices
// that hold n (bits at least 8: on smaller domains four rounds mix poorly),
// split into a high half of ceil(bits / 2) bits and a low half of the rest;
// an index the rounds take outside [0, n) goes through them again (cycle
// walking) until it lands inside, which keeps the map a bijection of [0, n).
// The domain is under 2n once n reaches 256, so the walk takes under 2
// passes on average, and exactly 1 when n is a power of two.
// CPU twin: src/cpu/shuffle.rs.

// #import shared/rng

struct Shuffle {
    n: u32,
    low_bits: u32,
    low_mask: u32,
    high_mask: u32,
    k0: u32,
    k1: u32,
    k2: u32,
    k3: u32,
}

fn shuffle_new(key: u32, n: u32) -> Shuffle {
    let bits = max(32u - countLeadingZeros(max(n, 1u) - 1u), 8u);
    let low = bits / 2u;
    let k0 = pcg_hash(key);
    let k1 = pcg_hash(k0);
    let k2 = pcg_hash(k1);
    let k3 = pcg_hash(k2);
    return Shuffle(n, low, (1u << low) - 1u, (1u << (bits - low)) - 1u, k0, k1, k2, k3);
}

// Position i (below s.n) of the order: the sample drawn there.
fn shuffle_index(s: Shuffle, i: u32) -> u32 {
    var x = i;
    loop {
        var hi = x >> s.low_bits;
        var lo = x & s.low_mask;
        hi ^= pcg_hash(lo ^ s.k0) & s.high_mask;
        lo ^= pcg_hash(hi ^ s.k1) & s.low_mask;
        hi ^= pcg_hash(lo ^ s.k2) & s.high_mask;
        lo ^= pcg_hash(hi ^ s.k3) & s.low_mask;
        x = (hi << s.low_bits) | lo;
        if x < s.n {
            break;
        }
    }
    return x;
}
