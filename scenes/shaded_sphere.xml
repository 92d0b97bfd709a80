<scene version="3.0.0">
    <!-- The original renderer's third result: the implicit sphere, classified by the
         three-colour transfer function and shaded by Blinn–Phong, lit by a directional
         light (the sun), a warm point light and the constant environment (ambient).
         The falloff band (0.25 of the radius 0.8) carries the gradient that gives the
         normals; its outer part is semi-transparent, its inner part opaque. -->
    <default name="spp" value="4"/>
    <default name="res" value="256"/>

    <integrator type="raymarch" id="integrator">
        <float name="step_size" value="0.005"/>
        <boolean name="jitter" value="false"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="35"/>
        <transform name="to_world">
            <lookat origin="2.2, -2.6, 1.6" target="0, 0, 0" up="0, 0, 1"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <shape type="cube">
        <bsdf type="null"/>
        <medium type="classified" name="interior">
            <volume type="implicit_sphere" name="volume">
                <point name="center" x="0" y="0" z="0"/>
                <float name="radius" value="0.8"/>
                <float name="falloff" value="0.25"/>
            </volume>
            <texture type="threecolour" name="transfer_function">
                <rgb name="low" value="0.15, 0.3, 0.9"/>
                <rgb name="mid" value="0.95, 0.9, 0.85"/>
                <rgb name="high" value="0.9, 0.2, 0.1"/>
                <float name="mid_position" value="0.4"/>
                <string name="opacity" value="0 0, 0.05 2, 0.6 4, 0.8 80, 1 80"/>
            </texture>
            <float name="range_min" value="0"/>
            <float name="range_max" value="1"/>
            <texture type="blinn_phong" name="shading">
                <float name="k_a" value="0.25"/>
                <float name="k_d" value="0.8"/>
                <float name="k_s" value="0.5"/>
                <float name="shininess" value="40"/>
            </texture>
        </medium>
    </shape>

    <emitter type="directional">
        <vector name="direction" value="-0.3, 0.6, -0.7"/>
        <rgb name="irradiance" value="1.1, 1.05, 1.0"/>
    </emitter>
    <emitter type="point">
        <point name="position" x="-2.5" y="-1.5" z="0.5"/>
        <rgb name="intensity" value="3.0, 1.8, 0.9"/>
    </emitter>
    <emitter type="constant">
        <rgb name="radiance" value="0.3, 0.32, 0.38"/>
    </emitter>
</scene>
